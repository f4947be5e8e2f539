"""Write the static leaderboard: an index of the sequences, a page per sequence, a page per run.

Layout of ``OUT``::

    index.html                  the sequences with results (leader, methods), the others folded
    sequences/NAME.html         one section per setup (reference first): per track the ranking
                                tables, Figure 1 across methods, AF against AP; its runs
    runs/RUN_ID.html            one run: heatmaps, error progression, losses, provenance
    runs/RUN_ID.csv             its long rows (as ``uncle-bench report --run RUN_ID``)
    runs/RUN_ID.losses.csv      its logged loss terms
    runs/RUN_ID/depth/*.png     predicted depth maps per stage (``depth_maps=``)
    bundles/NAME.json           a copy of each submission bundle a shown run came from
    static/site.css, sort.js    the only assets; nothing is fetched from the network

Templates are ``uncle_bench_leaderboard.resource("templates", "site", ...)``, assets
``resource("static", ...)``.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jinja2
import uncle_bench_leaderboard

import uncle_bench
from uncle_bench.core.registry import PluginError, Registries
from uncle_bench.evaluation.specs import METRIC_SPECS, PROTOCOL_VERSION
from uncle_bench.reporting.site import svg
from uncle_bench.reporting.site.data import (
    IDENTITY_TRACK,
    TRACKS,
    LeaderboardError,
    SiteRun,
    config_text,
    data_digest,
    page_name,
)
from uncle_bench.reporting.site.entries import not_learned, not_learned_stages
from uncle_bench.reporting.site.figures import stage_ticks
from uncle_bench.reporting.site.ranking import (
    Cell,
    Column,
    Table,
    entry_tables,
    runs_table,
    submission_parts,
)
from uncle_bench.reporting.site.reported_view import (
    REPORTED_LABEL,
    reported_labels,
    reported_tables,
)
from uncle_bench.reporting.site.sections import leader, sequence_sections
from uncle_bench.reporting.site.setups import setup_of
from uncle_bench.reporting.site.submissions import (
    BundleFile,
    copy_bundles,
    submission_of,
)
from uncle_bench.reporting.tables import long_table, summary_table

__all__ = ["DepthMapOptions", "SiteSummary", "TABLE_STYLES", "build_site", "page_name"]

#: what the sequence pages' tables are drawn with: the site's own or the paper tables
TABLE_STYLES = ("site", "paper")
#: a table builder: (runs, sequence, track) -> tables (see :mod:`.ranking`)
TableBuilder = Callable[[Sequence[SiteRun], str, str], list[Table]]


@dataclass
class DepthMapOptions:
    """``--depth-maps``: where the runs' checkpoints are and how many frames per dataset."""

    workdir: Path
    samples: int = 2


@dataclass
class SiteSummary:
    out: Path
    pages: list[Path] = field(default_factory=list)
    runs: int = 0
    notes: list[str] = field(default_factory=list)
    #: ``bundle PATH: REASON`` per bundle left out (``build_leaderboard(skip_rejected=True)``)
    skipped: list[str] = field(default_factory=list)


def _environment() -> jinja2.Environment:
    folder = uncle_bench_leaderboard.resource("templates", "site")

    def load(name: str) -> str:
        node = folder
        for part in name.split("/"):
            node = node / part
        return node.read_text(encoding="utf-8")

    env = jinja2.Environment(loader=jinja2.FunctionLoader(load), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=True)
    return env


def _copy_static(out: Path) -> None:
    target = out / "static"
    target.mkdir(parents=True, exist_ok=True)
    for node in uncle_bench_leaderboard.resource("static").iterdir():
        if node.is_file() and not node.name.startswith("."):
            (target / node.name).write_bytes(node.read_bytes())


def _sequence_kind(name: str, registered: bool) -> str:
    if not registered:
        return "not registered here"
    if name.startswith("synthetic-"):
        return "synthetic twin"
    return "registered"


def _sequences(runs: Sequence[SiteRun], registry: Registries) -> list[tuple[str, list[str], bool]]:
    """(name, datasets, registered) for every registered sequence, then any other with runs."""
    out = []
    registered = registry.names("sequences")
    for name in registered:
        try:
            datasets = registry.sequence(name)
        except PluginError:
            datasets = []
        out.append((name, datasets, True))
    for run in runs:
        if run.sequence not in registered and run.sequence not in [n for n, _, _ in out]:
            out.append((run.sequence, run.datasets, False))
    return out


# --------------------------------------------------------------------------------------------
# Run pages
# --------------------------------------------------------------------------------------------


def _progression(run: SiteRun, spec) -> str:
    """Paper Figure 1: the error on each dataset after each stage (column 0: untrained)."""
    matrix = run.matrix(spec.name)
    datasets = run.datasets
    series = [svg.Series(d, list(range(len(datasets) + 1)), [float(v) for v in matrix[:, j]])
              for j, d in enumerate(datasets)]
    return svg.line_plot(series, title=f"{spec.label}: error on each dataset after each stage",
                         y_label=f"{spec.label} ({spec.unit})", x_label="",
                         x_ticks=stage_ticks(datasets), log_y=False, markers=True,
                         element_id=f"progression-{spec.name}", css_class="plot progression")


def _loss_plots(run: SiteRun) -> tuple[str, str]:
    """The logged loss terms and the saturated share over the whole run, stage after stage (x:
    the step counted from the start of stage 1; dashed lines: where each stage starts)."""
    if not run.losses:
        return "", ""
    steps_of = {int(s["stage"]): int(s.get("steps") or 0) for s in run.stages}
    by_stage: dict[int, list[dict[str, Any]]] = {}
    for row in run.losses:
        by_stage.setdefault(int(row["stage"]), []).append(row)
    offsets, offset = {}, 0
    for k in sorted(set(by_stage) | {k for k in steps_of if k >= 1}):
        offsets[k] = offset
        logged = max((int(r["step"]) for r in by_stage.get(k, [])), default=0)
        offset += max(steps_of.get(k, 0), logged)
    names = sorted({r["name"] for r in run.losses if r["name"] != "saturated"},
                   key=lambda n: (n != "total", n))
    datasets = run.datasets
    vlines = [(offsets[k], f"{k}: {datasets[k - 1]}" if 0 < k <= len(datasets) else f"stage {k}")
              for k in sorted(offsets)]
    series, saturation = [], []
    for name in names + ["saturated"]:
        xs, ys = [], []
        for k in sorted(by_stage):
            points = sorted((int(r["step"]), float(r["value"])) for r in by_stage[k]
                            if r["name"] == name)
            for step, value in points:
                xs.append(offsets[k] + step)
                ys.append(value)
            xs.append(math.nan)  # a break between stages
            ys.append(math.nan)
        if name == "saturated":
            if any(math.isfinite(y) for y in ys):
                saturation.append(svg.Series("saturated share", xs, ys, colour="#e15759"))
        else:
            series.append(svg.Series(name, xs, ys))
    losses = svg.line_plot(series, title="Loss terms per logged step (mean over log_every steps)",
                           y_label="loss", x_label="step (from the start of stage 1)",
                           log_y=None, vlines=vlines, element_id="losses",
                           css_class="plot losses")
    sat = ""
    if saturation:
        sat = svg.line_plot(saturation, title="Saturation: share of pixels at the prediction "
                            "range's bounds", y_label="share", x_label="step (from the start "
                            "of stage 1)", y_range=(0.0, 1.0), vlines=vlines,
                            hlines=[(0.5, "warning above 50 %")], element_id="saturation",
                            css_class="plot saturation", height=240)
    return losses, sat


def _summary_table(run: SiteRun) -> Table:
    columns = [Column("metric", "Metric"), Column("unit", "Unit"),
               Column("af", "AF (%)", True), Column("ap", "AP", True),
               Column("spto", "SPTO", True), Column("missing", "Missing cells")]
    table = Table(id="summary", caption="Continual-learning metrics of this run",
                  columns=columns)
    if not run.rows:
        return table
    summary = summary_table(run.rows, [run.summary_run])
    fmts = {s.name: s.fmt for s in METRIC_SPECS}
    for rec in summary.to_dict("records"):
        fmt = fmts.get(rec["metric"], ".2f")

        def cell(v: float, f: str) -> Cell:
            return Cell(svg.format_value(v, f), v if math.isfinite(v) else None)

        table.rows.append([
            Cell(rec["metric"], rec["metric"]), Cell(rec["unit"], rec["unit"]),
            cell(rec["average_forgetting_pct"], ".2f"), cell(rec["average_performance"], fmt),
            cell(rec["spto"], fmt), Cell(rec["missing"] or "none", rec["missing"]),
        ])
    return table


def _hms(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "unknown"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _provenance(run: SiteRun, sequence_href: str) -> list[tuple[str, Any, str | None]]:
    r = run.run
    wall, threads = r.get("wall_time_s"), r.get("num_threads")
    cost = wall * threads if wall is not None and threads else None
    rows: list[tuple[str, Any, str | None]] = [
        ("run id", run.id, None),
        ("status", run.status, None),
        ("source", run.source, None),
        ("track", TRACKS.get(run.track, run.track), None),
        ("model", r.get("model"), None),
        ("strategy", r.get("strategy"), None),
        ("sequence", run.sequence, sequence_href),
        ("datasets", " → ".join(run.datasets), None),
        ("seed", r.get("seed"), None),
        ("preset", r.get("preset") or "none", None),
        ("setup", setup_of(run).title, None),
        ("harness version", r.get("harness_version"), None),
        ("torch version", r.get("torch_version"), None),
        ("evaluation protocol version", r.get("protocol_version") or "unknown", None),
        ("device", r.get("device"), None),
        ("threads", threads if threads is not None else "unknown", None),
        ("config hash", r.get("config_hash"), None),
        ("data fingerprint", data_digest(run) or "not recorded", None),
        ("created", r.get("created_at"), None),
        ("finished", r.get("finished_at") or "–", None),
        ("wall time", "unknown" if wall is None else f"{wall:.1f} s ({_hms(wall)})", None),
        ("compute cost", "unknown" if cost is None
         else f"{cost:.1f} CPU-seconds (wall time × {threads} threads)", None),
    ]
    sub = run.submission
    if sub is not None:
        rows.insert(3, ("submitted by", sub.badge, None))
        rows.insert(4, ("bundle", sub.bundle, f"../{sub.href}" if sub.href else None))
        rows.insert(5, ("verified by rerun", "yes: verify-bundle --rerun reproduced it exactly"
                        if sub.verified else "no", None))
    return [(k, "" if v is None else str(v), href) for k, v, href in rows]


def _run_page(env, run: SiteRun, out: Path, depth: DepthMapOptions | None,
              registry: Registries, summary: SiteSummary) -> Path:
    name = page_name(run.id)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    long_table(run.rows).to_csv(runs_dir / f"{name}.csv", index=False)
    losses_csv = None
    if run.losses:
        import pandas as pd

        pd.DataFrame(run.losses, columns=["run_id", "stage", "step", "name", "value"]).to_csv(
            runs_dir / f"{name}.losses.csv", index=False)
        losses_csv = f"{name}.losses.csv"
    specs = list(METRIC_SPECS)
    heatmaps = [svg.heatmap(run.matrix(s.name), run.datasets,
                            title=f"{s.label}: a_j^k", unit=s.unit, fmt=s.fmt,
                            element_id=f"heatmap-{s.name}",
                            not_learned=not_learned_stages(run, s.name))
                for s in specs] if run.rows else []
    progression = [_progression(run, s) for s in specs] if run.rows else []
    loss_svg, saturation_svg = _loss_plots(run)
    depth_maps = None
    if depth is not None:
        from uncle_bench.reporting.site.depth_maps import render_depth_maps

        depth_maps = render_depth_maps(run, workdir=depth.workdir,
                                       out_dir=runs_dir / name / "depth", registry=registry,
                                       samples=depth.samples, link_prefix=f"{name}/depth/")
    stages = [{"stage": s.get("stage"), "train_dataset": s.get("train_dataset"),
               "steps": s.get("steps"), "wall_time_s": s.get("wall_time_s"),
               "stage_key": s.get("stage_key"), "checkpoint": s.get("checkpoint")}
              for s in run.stages]
    sequence_href = f"../sequences/{page_name(run.sequence)}.html"
    page = runs_dir / f"{name}.html"
    page.write_text(env.get_template("run.html.j2").render(
        root="../", title=f"Run {run.id[:8]}: {run.run.get('model')} + "
        f"{run.run.get('strategy')} on {run.sequence}",
        run=run, facts=_provenance(run, sequence_href), sequence_href=sequence_href,
        plugins=list(run.run.get("plugins") or []),
        fingerprints=dict(run.run.get("data_fingerprints") or {}),
        config_json=config_text(run.run.get("config")),
        stages=stages, summary=_summary_table(run), heatmaps=heatmaps,
        progression=progression, loss_svg=loss_svg, saturation_svg=saturation_svg,
        csv=f"{name}.csv", losses_csv=losses_csv, depth_maps=depth_maps,
        missing=run.missing() if run.rows else [], identity_track=run.track == IDENTITY_TRACK,
        warnings=not_learned(run), badges=submission_parts(run),
        version=uncle_bench.__version__,
    ), encoding="utf-8")
    summary.pages.append(page)
    return page


# --------------------------------------------------------------------------------------------
# Sequence pages and the index
# --------------------------------------------------------------------------------------------


def _sequence_page(env, name: str, datasets: list[str], registered: bool,
                   runs: Sequence[SiteRun], out: Path, table_builder: TableBuilder,
                   tables: str, summary: SiteSummary) -> Path:
    mine = [r for r in runs if r.sequence == name]
    sections = sequence_sections(mine, name, datasets, table_builder=table_builder,
                                 tables=tables)
    page = out / "sequences" / f"{page_name(name)}.html"
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(env.get_template("sequence.html.j2").render(
        root="../", title=f"Sequence {name}", name=name, datasets=datasets,
        kind=_sequence_kind(name, registered), sections=sections,
        reported=reported_tables(name), reported_label=REPORTED_LABEL,
        runs=runs_table(mine, "runs") if mine else None,
        complete=sum(1 for r in mine if r.complete), total=len(mine),
        version=uncle_bench.__version__,
    ), encoding="utf-8")
    summary.pages.append(page)
    return page


_INDEX_COLUMNS = [
    Column("sequence", "Sequence"), Column("kind", "Kind"), Column("datasets", "Datasets"),
    Column("leader", "Leader", False, "the entry ranked 1 alone by Average Performance (MAE) "
           "in the sequence's reference setup, standard track"),
    Column("methods", "Methods", True, "model + strategy pairs with a complete run"),
    Column("complete", "Complete", True, "runs with status complete and every a_j^k"),
    Column("identity", "Identity", True, "complete runs on the dataset-identity track"),
    Column("all", "All", True, "all runs, including running, failed, interrupted"),
    Column("reported", "Paper tables", False, "the tables the paper reports for this sequence, "
           "shown on its page apart from the measured results"),
]


def _index_tables(sequences, runs: Sequence[SiteRun]) -> tuple[Table, Table]:
    """The sequences with runs (leader, methods, counts) and those without any."""
    table = Table(id="sequences", caption="Sequences with results", columns=list(_INDEX_COLUMNS))
    empty = Table(id="empty-sequences", caption="Registered sequences without results",
                  columns=_INDEX_COLUMNS[:3] + _INDEX_COLUMNS[-1:])
    for name, datasets, registered in sequences:
        mine = [r for r in runs if r.sequence == name]
        kind = _sequence_kind(name, registered)
        first = [Cell(name, name, href=f"sequences/{page_name(name)}.html"), Cell(kind, kind),
                 Cell(" → ".join(datasets), " ".join(datasets), css="wrap")]
        labels = " ".join(reported_labels(name))
        paper = Cell(labels or "–", labels,
                     href=f"sequences/{page_name(name)}.html#reported" if labels else None)
        if not mine:
            empty.rows.append(first + [paper])
            continue
        complete = [r for r in mine if r.complete]
        identity = sum(1 for r in complete if r.track == IDENTITY_TRACK)
        best = leader(mine, name)
        table.rows.append(first + [
            Cell(best.text, best.text, title=best.title, css="wrap"),
            Cell(str(best.methods), best.methods),
            Cell(str(len(complete)), len(complete)),
            Cell(str(identity), identity),
            Cell(str(len(mine)), len(mine)),
            paper,
        ])
    return table, empty


#: the file that marks a folder as a site this module wrote (so a rebuild may replace it)
MARKER = ".uncle-bench-site"


def _prepare_out(out: Path) -> None:
    """Create ``out``; a folder that is neither empty nor an earlier build is refused (so a
    workdir with its checkpoints under ``runs/`` is never touched); an earlier build's pages are
    removed first, so a run that is gone leaves no page behind."""
    if out.exists() and not out.is_dir():
        raise LeaderboardError(f"--out {out}: is a file, expected a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).is_file():
        raise LeaderboardError(f"--out {out}: the folder is not empty and not an uncle-bench "
                               "site; choose a new or empty folder")
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("runs", "sequences", "static", "bundles"):
        if (out / stale).is_dir():
            shutil.rmtree(out / stale)
    (out / MARKER).write_text(f"uncle-bench {uncle_bench.__version__} leaderboard\n")


def build_site(out: str | Path, runs: Sequence[SiteRun], *, registry: Registries | None = None,
               depth_maps: DepthMapOptions | None = None,
               table_builder: TableBuilder = entry_tables, tables: str = "site",
               sources: Sequence[str] = (), notes: Sequence[str] = (),
               bundle_files: Mapping[str, BundleFile] | None = None,
               verified: frozenset[str] = frozenset()) -> SiteSummary:
    """Write the whole site under ``out`` (created; files of an earlier build are overwritten).

    :param runs: the runs to show (:func:`~uncle_bench.reporting.site.data.runs_from_store`,
        :func:`~uncle_bench.reporting.site.data.runs_from_bundles`).
    :param registry: lists the sequences (default: the process-wide registry).
    :param depth_maps: make the predicted depth maps per stage from the checkpoints.
    :param table_builder: makes the sequence pages' tables (:func:`~.ranking.entry_tables`).
    :param tables: ``"site"`` (``table_builder``) or ``"paper"``: the paper tables
        (:func:`~.ranking.paper_tables_html`), per track; a track falls back to
        ``table_builder`` where the paper-tables module is not installed.
    :param sources: what the runs were read from, for the footer (no URLs with passwords).
    :param notes: lines shown on the index (e.g. duplicate runs left out).
    :param bundle_files: the bundle file of each bundle run
        (:func:`~uncle_bench.reporting.site.submissions.index_bundles`): its badge links to a
        copy of it under ``bundles/``.
    :param verified: content hashes of bundles ``verify-bundle --rerun`` reproduced
        (:func:`~uncle_bench.reporting.site.submissions.load_verified`).
    """
    if registry is None:
        from uncle_bench.core.loader import get_registry

        registry = get_registry()
    out = Path(out)
    if tables not in TABLE_STYLES:
        raise LeaderboardError(f"--tables {tables!r}: expected one of {', '.join(TABLE_STYLES)}")
    _prepare_out(out)
    summary = SiteSummary(out=out, runs=len(runs), notes=list(notes))
    env = _environment()
    _copy_static(out)
    for run in runs:
        run.submission = submission_of(run, bundle_files, verified)
    copy_bundles(bundle_files or {}, list(runs), out)
    for run in runs:
        _run_page(env, run, out, depth_maps, registry, summary)
    sequences = _sequences(runs, registry)
    for name, datasets, registered in sequences:
        _sequence_page(env, name, datasets, registered, runs, out, table_builder, tables,
                       summary)
    index = out / "index.html"
    table, empty = _index_tables(sequences, runs)
    index.write_text(env.get_template("index.html.j2").render(
        root="", title="uncle-bench leaderboard", table=table, empty=empty,
        runs=len(runs), complete=sum(1 for r in runs if r.complete), sources=list(sources),
        notes=list(notes), protocol=PROTOCOL_VERSION, version=uncle_bench.__version__,
        depth_maps=depth_maps is not None,
    ), encoding="utf-8")
    summary.pages.append(index)
    return summary
