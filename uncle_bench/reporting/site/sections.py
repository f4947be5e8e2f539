"""What a sequence page shows, per setup (:mod:`.setups`) and track: the ranking tables
(:mod:`.ranking`, or the paper tables), the Figure-1 plots and the stability-plasticity scatter
(:mod:`.figures`); and the leader a sequence has on the index."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

from uncle_bench.evaluation.ranking import best_entries, rank_entries
from uncle_bench.evaluation.specs import spec
from uncle_bench.reporting.site import figures
from uncle_bench.reporting.site.data import STANDARD_TRACK, TRACKS, SiteRun
from uncle_bench.reporting.site.entries import Entry, group_entries
from uncle_bench.reporting.site.ranking import Table, paper_tables_html
from uncle_bench.reporting.site.setups import Setup, reference_setup, setup_of, setup_sections

__all__ = ["FIGURE_METRIC", "Leader", "SectionView", "TrackView", "leader", "sequence_sections"]

#: the error metric of the pictures across methods and of the index's leader
FIGURE_METRIC = "mae"


@dataclass
class TrackView:
    id: str
    title: str
    complete: int
    tables: list[Table] = field(default_factory=list)
    html: str | None = None
    progression: list[str] = field(default_factory=list)
    scatter: str = ""


@dataclass
class SectionView:
    setup: Setup
    reference: bool
    complete: int
    total: int
    tracks: list[TrackView] = field(default_factory=list)

    @property
    def id(self) -> str:
        return self.setup.id


def _track(runs: Sequence[SiteRun], name: str, datasets: list[str], track: str, prefix: str,
           table_builder: Callable, tables: str) -> TrackView:
    mine = [r for r in runs if r.track == track]
    view = TrackView(track, TRACKS[track], sum(1 for r in mine if r.complete))
    if not view.complete:
        return view
    view.html = paper_tables_html(mine, name, track) if tables == "paper" else None
    view.tables = table_builder(mine, name, track) if view.html is None else []
    entries = group_entries(mine)
    metric = spec(FIGURE_METRIC)
    view.progression = figures.progression_plots(entries, datasets, metric,
                                                 id_prefix=f"{prefix}-{track}")
    view.scatter = figures.stability_plasticity(entries, metric, id_prefix=f"{prefix}-{track}")
    return view


def sequence_sections(runs: Sequence[SiteRun], name: str, datasets: list[str], *,
                      table_builder: Callable, tables: str = "site") -> list[SectionView]:
    """The sections of ``name``'s page, the reference setup first; a track appears in a section
    when the section has runs on it (the reference section always shows the standard track)."""
    out = []
    for section in setup_sections(runs, name):
        view = SectionView(section.setup, section.reference,
                           sum(1 for r in section.runs if r.complete), len(section.runs))
        columns = datasets or (section.runs[0].datasets if section.runs else [])
        for track in TRACKS:
            if any(r.track == track for r in section.runs) or (
                    section.reference and track == STANDARD_TRACK):
                view.tracks.append(_track(section.runs, name, columns, track, section.setup.id,
                                          table_builder, tables))
        out.append(view)
    return out


@dataclass
class Leader:
    """The index's leader of a sequence: the entry ranked 1 alone by the reference setup's
    Average Performance (MAE, standard track), or why there is none."""

    text: str
    methods: int
    #: what the leader was chosen in (the tooltip)
    title: str = ""


def _ranked_names(entries: list[Entry]) -> tuple[list[str], list[str], int]:
    ranks = rank_entries({i: e.scores(FIGURE_METRIC, "average_performance")
                          for i, e in enumerate(entries)})
    best = [entries[i].name for i in best_entries(ranks)]
    first = [entries[r.name].name for r in ranks if r.ranked and r.rank_lo == 1]
    return best, first, sum(1 for r in ranks if r.ranked)


def leader(runs: Sequence[SiteRun], name: str) -> Leader:
    """:class:`Leader` of ``name`` from ``runs`` (any sequences)."""
    mine = [r for r in runs if r.sequence == name and r.complete]
    methods = len({(r.run.get("model"), r.run.get("strategy")) for r in mine})
    reference = reference_setup(name)
    entries = group_entries([r for r in mine if r.track == STANDARD_TRACK
                             and setup_of(r) == reference])
    if not mine:
        return Leader("–", 0)
    if not entries:
        return Leader(f"no {reference.preset}-preset results yet", methods)
    best, first, ranked = _ranked_names(entries)
    where = (f"{reference.title}, standard track: ranked by Average Performance of MAE over "
             f"{ranked} ranked entr{'y' if ranked == 1 else 'ies'}")
    if best:
        return Leader(best[0], methods, where)
    if ranked >= 2:
        return Leader("no single leader: " + ", ".join(first) + " share rank 1", methods, where)
    if ranked == 1:
        return Leader(f"{first[0]} (the only ranked entry)", methods, where)
    return Leader("none ranked yet (needs >= 3 seeds)", methods, where)
