/* uncle-bench leaderboard: sortable tables, no dependencies.
 *
 * Every <table class="sortable"> (the site's tables) and <table class="uncle-table"> (the paper
 * tables, with grouped two-row headers) sorts by a column when its header is clicked (or
 * Enter/Space on a focused header); a second click reverses the order. A cell's data-sort or
 * data-value attribute is what is compared, else its text; a column is numeric when its header
 * says data-type="number" or all its values are numbers. Empty values sort last in either
 * direction; equal values keep their order. The page address may ask for a sort on load:
 * ?sort=KEY or ?sort=KEY:desc sorts every table with a column header data-key="KEY" (used by the
 * tests, handy for links).
 */
(function () {
  "use strict";

  var NUMBER = /^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$/;

  /* The column index of every leaf header (colspan 1) of the table's head, rowspans and colspans
   * followed as the browser lays them out. */
  function headerColumns(table) {
    var taken = [], out = [];
    var rows = table.tHead ? table.tHead.rows : [];
    for (var r = 0; r < rows.length; r++) {
      taken[r] = taken[r] || [];
      var col = 0;
      for (var c = 0; c < rows[r].cells.length; c++) {
        var th = rows[r].cells[c];
        while (taken[r][col]) { col++; }
        var span = th.colSpan || 1, down = th.rowSpan || 1;
        for (var dr = 0; dr < down; dr++) {
          taken[r + dr] = taken[r + dr] || [];
          for (var dc = 0; dc < span; dc++) { taken[r + dr][col + dc] = true; }
        }
        if (span === 1) { out.push([th, col]); }
        col += span;
      }
    }
    return out;
  }

  function raw(row, index) {
    var cell = row.cells[index];
    if (!cell) { return ""; }
    if (cell.hasAttribute("data-sort")) { return cell.getAttribute("data-sort"); }
    if (cell.hasAttribute("data-value")) { return cell.getAttribute("data-value"); }
    return cell.textContent.trim();
  }

  function sortBy(table, th, index, descending) {
    var body = table.tBodies[0];
    if (!body) { return; }
    var rows = Array.prototype.slice.call(body.rows);
    var values = rows.map(function (row) { return raw(row, index); });
    var numeric = th.getAttribute("data-type") === "number" || (
      th.getAttribute("data-type") !== "text" &&
      values.every(function (v) { return v === "" || NUMBER.test(v); }));
    var keyed = rows.map(function (row, i) {
      var v = values[i];
      var key = v === "" ? null : (numeric ? parseFloat(v) : v.toLowerCase());
      if (numeric && key !== null && isNaN(key)) { key = null; }
      return [key, i, row];
    });
    keyed.sort(function (a, b) {
      if (a[0] === null || b[0] === null) {
        return a[0] === b[0] ? a[1] - b[1] : (a[0] === null ? 1 : -1);
      }
      var c = a[0] < b[0] ? -1 : (a[0] > b[0] ? 1 : 0);
      return (descending ? -c : c) || a[1] - b[1];
    });
    keyed.forEach(function (k) { body.appendChild(k[2]); });
    Array.prototype.forEach.call(table.querySelectorAll("thead th"), function (h) {
      h.removeAttribute("aria-sort");
    });
    th.setAttribute("aria-sort", descending ? "descending" : "ascending");
    table.setAttribute("data-sorted-by",
                       (th.getAttribute("data-key") || index) + (descending ? ":desc" : ":asc"));
  }

  function init(table) {
    headerColumns(table).forEach(function (pair) {
      var th = pair[0], index = pair[1];
      var toggle = function () {
        sortBy(table, th, index, th.getAttribute("aria-sort") === "ascending");
      };
      th.classList.add("sort-header");
      if (!th.hasAttribute("tabindex")) { th.setAttribute("tabindex", "0"); }
      th.addEventListener("click", toggle);
      th.addEventListener("keydown", function (e) {
        if (e.key === "Enter" || e.key === " ") { e.preventDefault(); toggle(); }
      });
    });
  }

  function tables() {
    return document.querySelectorAll("table.sortable, table.uncle-table");
  }

  function sortFromAddress() {
    var match = /[?&]sort=([^&#]*)/.exec(window.location.search);
    if (!match) { return; }
    var parts = decodeURIComponent(match[1]).split(":");
    var key = parts[0], descending = parts[1] === "desc";
    Array.prototype.forEach.call(tables(), function (table) {
      headerColumns(table).forEach(function (pair) {
        if (pair[0].getAttribute("data-key") === key) {
          sortBy(table, pair[0], pair[1], descending);
        }
      });
    });
  }

  function start() {
    Array.prototype.forEach.call(tables(), init);
    sortFromAddress();
  }

  if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", start);
  } else {
    start();
  }
}());
