"""The static leaderboard site (``uncle-bench leaderboard build``).

* :mod:`.data`: the runs to show (from a results database and/or submission bundles), which runs
  are seeds of one entry (:func:`comparability_key`) and which track a run is on.
* :mod:`.setups`: one setup (preset, protocol, harness major version) per ranking table; the
  reference setup each sequence page leads with; ``smoke`` is never ranked.
* :mod:`.entries`: the rows of a ranking (one per comparability key, a seed once), their
  labels, and "did not learn" (:mod:`uncle_bench.evaluation.stage_check`).
* :mod:`.ranking`: the sortable tables (ranks and intervals from
  :mod:`uncle_bench.evaluation.ranking`, or the paper tables).
* :mod:`.sections`: a sequence page's sections per setup and track; the index's leader.
* :mod:`.figures`: Figure 1 across methods and the stability-plasticity scatter.
* :mod:`.submissions`: badges, bundle links and the "verified by rerun" record.
* :mod:`.svg`, :mod:`.scatter`: the pictures (heatmap, line plots, scatter), drawn as SVG here.
* :mod:`.build`: the pages, from the jinja2 templates in ``uncle_bench_leaderboard``.
* :mod:`.depth_maps`: predicted depth maps per stage from the checkpoints (optional).

The site needs no network: its only assets are ``static/site.css`` and ``static/sort.js``.
"""

from __future__ import annotations

from pathlib import Path

from uncle_bench.core.registry import Registries
from uncle_bench.reporting.site.build import (
    TABLE_STYLES,
    DepthMapOptions,
    SiteSummary,
    build_site,
    page_name,
)
from uncle_bench.reporting.site.data import (
    IDENTITY_TRACK,
    STANDARD_TRACK,
    TRACKS,
    LeaderboardError,
    SiteRun,
    comparability_key,
    merge_runs,
    runs_from_bundles,
    runs_from_store,
    track_of,
)

__all__ = [
    "IDENTITY_TRACK",
    "STANDARD_TRACK",
    "TRACKS",
    "DepthMapOptions",
    "LeaderboardError",
    "SiteRun",
    "SiteSummary",
    "TABLE_STYLES",
    "build_site",
    "build_leaderboard",
    "collect_runs",
    "comparability_key",
    "merge_runs",
    "page_name",
    "runs_from_bundles",
    "runs_from_store",
    "track_of",
]


def _shown(url: str) -> str:
    """A database for the footer: the file name of an SQLite file, else the dialect only (a URL
    may hold a password)."""
    from uncle_bench.results.store import normalize_url

    url = normalize_url(url)
    if url.startswith("sqlite:///"):
        return f"database {Path(url[len('sqlite:///'):]).name}"
    return f"database ({url.split(':', 1)[0]})"


def collect_runs(db: str | None = None, bundles: str | Path | None = None, *,
                 registry: Registries | None = None,
                 rejected: list[tuple[Path, str]] | None = None,
                 ) -> tuple[list[SiteRun], list[str], list[str]]:
    """``(runs, sources, notes)`` from the database ``db`` (SQLAlchemy URL or SQLite path; it must
    exist) and/or the bundle folder ``bundles``; a run in both is shown once (the database's).
    With ``rejected`` (a list), a refused bundle is left out and appended to it as ``(path,
    reason)`` instead of raising (:func:`~.data.runs_from_bundles`)."""
    from uncle_bench.results.store import ResultStore, normalize_url, shown_status

    groups, sources = [], []
    if db is not None:
        url = normalize_url(db)
        if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).exists():
            raise LeaderboardError(f"--db {db}: results database does not exist")
        store = ResultStore(db)
        try:
            found = runs_from_store(store, registry)
        finally:
            store.close()
        for run in found:  # "orphaned": running, but no live process holds its lease
            run.run["status"] = shown_status(run.run)
        groups.append(found)
        sources.append(_shown(db))
    if bundles is not None:
        groups.append(runs_from_bundles(bundles, registry, rejected=rejected))
        sources.append(f"bundles in {Path(bundles).name}")
    runs, notes = merge_runs(*groups)
    return runs, sources, notes


def build_leaderboard(out: str | Path, *, db: str | None = None,
                      bundles: str | Path | None = None, registry: Registries | None = None,
                      depth_maps: DepthMapOptions | None = None,
                      tables: str = "site", verified: str | Path | None = None,
                      skip_rejected: bool = False) -> SiteSummary:
    """:func:`collect_runs` then :func:`build_site`: what ``uncle-bench leaderboard build`` does.
    ``verified`` is the record of bundles ``verify-bundle --rerun`` reproduced
    (:func:`~uncle_bench.reporting.site.submissions.load_verified`). With ``skip_rejected``, a
    bundle that is refused does not stop the build: it is left out, the rest is built, and
    ``summary.skipped`` names it (``bundle PATH: REASON``); without, it raises
    :class:`LeaderboardError` naming it."""
    from uncle_bench.reporting.site.submissions import index_bundles, load_verified

    if registry is None:
        from uncle_bench.core.loader import get_registry

        registry = get_registry()
    hashes = load_verified(verified) if verified is not None else frozenset()
    rejected: list[tuple[Path, str]] | None = [] if skip_rejected else None
    runs, sources, notes = collect_runs(db, bundles, registry=registry, rejected=rejected)
    summary = build_site(out, runs, registry=registry, depth_maps=depth_maps, sources=sources,
                         notes=notes, tables=tables,
                         bundle_files=None if bundles is None else index_bundles(bundles, runs),
                         verified=hashes)
    summary.skipped = [f"bundle {path}: {reason}" for path, reason in rejected or []]
    return summary
