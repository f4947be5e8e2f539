"""Render :mod:`uncle_bench.reporting.paper_table` tables as LaTeX, Markdown, tidy CSV or HTML.

``render_tables(tables, fmt) -> str``, ``fmt`` one of :data:`FORMATS`:

* ``latex``: a ``table*`` per table, booktabs (``\\toprule``, a ``\\cmidrule`` under each column
  group, ``\\midrule`` between models, ``\\bottomrule``), cells ``mean [low, high]`` (the 95 %
  bootstrap interval over seeds), a seed-count column ``$n$`` and a rank column (``1``,
  ``1--2``; ``--`` unranked), names escaped (``nyu\\_v2``). Needs ``\\usepackage{booktabs}``.
* ``md``: a GitHub-flavoured Markdown table per table, cells ``mean [low, high]``, a ``Rank``
  column (``1``, ``1-2``, or why the row is unranked: ``needs >= 3 seeds``).

In every format a cell is bold only when it is the one row significantly best in its column
(:func:`uncle_bench.evaluation.ranking.best_entries`); ranks, intervals and bold come from
:func:`uncle_bench.evaluation.ranking.rank_entries` through the table model.
* ``csv``: tidy, one line per (sequence, setup, model, strategy, config, CL metric, metric):
  :data:`~uncle_bench.reporting.paper_table.TIDY_COLUMNS` (csv module, full float precision,
  empty for NaN / unknown).
* ``html``: one self-contained page (inline CSS, no script, no link, nothing fetched).

The templates are package data of ``uncle_bench_leaderboard`` (``templates/table.tex.j2``,
``table.md.j2``, ``table.html.j2``), read through ``uncle_bench_leaderboard.resource``.
``render_html_table(table) -> str`` renders one table as an HTML ``<table>`` fragment
(``templates/table.fragment.html.j2``, the page's own building block) for the static site: a
numeric ``<td>`` carries ``data-value`` (the unrounded mean, empty when missing), ``data-low``
and ``data-high`` (the interval), ``data-rank`` (``1``, ``1-2``, empty when unranked) and the
class ``best``; the rank column's ``<td>`` carries ``data-value`` (the rank's lower end); a column
header carries ``data-key`` (the column key, ``rank`` for the rank column) and
``data-lower-is-better``. Its
template context is ``table`` (a :class:`~uncle_bench.reporting.paper_table.SequenceTable`).
The LaTeX template uses the delimiters ``<< >>``, ``<% %>`` and ``<# #>`` (LaTeX is full of
braces); the others jinja's defaults.
"""

from __future__ import annotations

import csv
import io
import math
import re
from typing import Any, Iterable, Sequence

import jinja2
import uncle_bench_leaderboard

from uncle_bench.reporting.paper_table import TIDY_COLUMNS, SequenceTable, tidy_records

__all__ = ["FORMATS", "TEMPLATES", "HTML_FRAGMENT", "render_tables", "render_html_table",
           "latex_escape", "markdown_escape", "markdown_table"]

FORMATS = ("latex", "md", "csv", "html")
TEMPLATES = {"latex": "table.tex.j2", "md": "table.md.j2", "html": "table.html.j2"}
HTML_FRAGMENT = "table.fragment.html.j2"
#: short names of the column groups, for formats without grouped headers (Markdown)
GROUP_SHORT = {"average_forgetting_pct": "AF", "average_performance": "AP", "spto": "SPTO"}

_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
    "<": r"\textless{}", ">": r"\textgreater{}",
}
_LATEX_RE = re.compile("|".join(re.escape(c) for c in _LATEX_SPECIAL))
#: Markdown specials; ``_`` only at a word's edge (GFM never emphasises ``nyu_v2``)
_MD_RE = re.compile(r"([\\`*|<>\[\]]|(?<![A-Za-z0-9])_|_(?![A-Za-z0-9]))")


def latex_escape(value: Any) -> str:
    """Text safe in LaTeX text mode: ``nyu_v2`` -> ``nyu\\_v2``, ``%`` -> ``\\%``."""
    return _LATEX_RE.sub(lambda m: _LATEX_SPECIAL[m.group()], str(value))


def markdown_escape(value: Any) -> str:
    """Text safe in a Markdown table cell (``|``, ``*``, backticks, ``_`` at a word's edge ...
    backslashed; ``nyu_v2`` stays as it is)."""
    return _MD_RE.sub(r"\\\1", str(value))


def markdown_table(df: Any) -> str:
    """A pandas DataFrame as a GitHub-flavoured Markdown table: a header row, a ``---`` rule
    (right-aligned for numeric columns), one line per row; floats with 6 significant digits,
    NaN and None as empty cells, every cell escaped (:func:`markdown_escape`)."""
    import pandas as pd

    def cell(value: Any) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return ""
        if isinstance(value, float):
            return format(value, ".6g")
        return markdown_escape(value)

    columns = [str(c) for c in df.columns]
    numeric = [pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
               for c in df.columns]
    lines = ["| " + " | ".join(markdown_escape(c) for c in columns) + " |",
             "|" + "|".join("---:" if n else "---" for n in numeric) + "|"]
    for row in df.itertuples(index=False, name=None):
        lines.append("| " + " | ".join(cell(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def _load(name: str) -> str | None:
    node = uncle_bench_leaderboard.resource("templates", name)
    return node.read_text(encoding="utf-8") if node.is_file() else None


def _latex_label(tables: Sequence[SequenceTable]) -> list[str]:
    """``tab:<sequence>`` per table, ``-2``, ``-3`` ... for further setups of one sequence."""
    seen: dict[str, int] = {}
    out = []
    for table in tables:
        base = "tab:" + re.sub(r"[^A-Za-z0-9]+", "-", table.sequence).strip("-")
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return out


def _group_spans(table: SequenceTable, offset: int) -> list[tuple[Any, int, int]]:
    """``(group, first, last)`` 1-based column numbers of each group after ``offset`` columns."""
    out, start = [], offset + 1
    for group in table.groups:
        out.append((group, start, start + len(group.columns) - 1))
        start += len(group.columns)
    return out


def _value(x: float) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else repr(float(x))


def _rank_label(rank: Any) -> str:
    """A rank column's text: ``"1"``, ``"1-2"``, or why the row is unranked."""
    if rank is None:
        return ""
    return rank.rank_text or rank.reason


def _environment(fmt: str) -> jinja2.Environment:
    options: dict[str, Any] = dict(loader=jinja2.FunctionLoader(_load), trim_blocks=True,
                                   lstrip_blocks=True, keep_trailing_newline=True,
                                   undefined=jinja2.StrictUndefined)
    if fmt == "latex":
        options.update(block_start_string="<%", block_end_string="%>",
                       variable_start_string="<<", variable_end_string=">>",
                       comment_start_string="<#", comment_end_string="#>", autoescape=False)
    else:
        options.update(autoescape=fmt == "html")
    env = jinja2.Environment(**options)
    env.filters.update(tex=latex_escape, md=markdown_escape, value=_value)
    env.globals.update(group_spans=_group_spans, group_short=GROUP_SHORT, rank_label=_rank_label)
    return env


def render_csv(tables: Iterable[SequenceTable]) -> str:
    """The tidy CSV (:data:`~uncle_bench.reporting.paper_table.TIDY_COLUMNS`)."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=TIDY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for record in tidy_records(tables):
        out = {}
        for key, value in record.items():
            if value is None:
                out[key] = ""
            elif isinstance(value, bool):
                out[key] = "true" if value else "false"
            elif isinstance(value, float):
                out[key] = _value(value)
            else:
                out[key] = value
        writer.writerow(out)
    return buffer.getvalue()


def render_tables(tables: Sequence[SequenceTable], fmt: str) -> str:
    """All ``tables`` in one document of format ``fmt`` (:data:`FORMATS`)."""
    tables = list(tables)
    if fmt == "csv":
        return render_csv(tables)
    if fmt not in TEMPLATES:
        raise ValueError(f"unknown table format {fmt!r}; expected {', '.join(FORMATS)}")
    template = _environment(fmt).get_template(TEMPLATES[fmt])
    return template.render(tables=tables, labels=_latex_label(tables))


def render_html_table(table: SequenceTable) -> str:
    """One table as an HTML ``<table>`` fragment (for the static site's sortable tables)."""
    return _environment("html").get_template(HTML_FRAGMENT).render(table=table)
