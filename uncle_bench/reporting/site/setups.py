"""Setups: what a ranking table may hold. A table only ever holds results of one setup: the
preset, the evaluation protocol version and the harness's major version. Runs of one setup that
differ in anything else (thread count, device, exact harness version, data, configuration) may
share its table as separate, labelled rows (:mod:`.entries`), never averaged together.

Each sequence page leads with its **reference setup**: the ``quick`` preset on the synthetic
twins (sequences named ``synthetic-*``), the ``paper`` preset on real data, at this harness's
protocol and major version; every other setup is a section of its own after it. The ``smoke``
preset is a test preset: its runs are listed, never ranked.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import uncle_bench
from uncle_bench.evaluation.specs import PROTOCOL_VERSION
from uncle_bench.reporting.site.data import SiteRun, page_name

__all__ = ["Setup", "SetupSection", "UNRANKED_PRESETS", "reference_setup", "setup_of",
           "setup_sections"]

#: presets whose runs are listed but never ranked, with the reason shown
UNRANKED_PRESETS = {"smoke": "smoke is a test preset: its runs are listed, never ranked"}
#: the order of the other sections' presets (others after them by name, no preset last)
_PRESET_ORDER = ("paper", "quick")


def _major(version: Any) -> str | None:
    if version is None or str(version) == "":
        return None
    return str(version).split(".")[0]


@dataclass(frozen=True)
class Setup:
    """``(preset, protocol version, harness major version)``; ``None`` where a run lacks it."""

    preset: str | None
    protocol: str | None
    harness_major: str | None

    @property
    def id(self) -> str:
        """The section's HTML id, e.g. ``setup-quick-p1-h0``."""
        return page_name(f"setup-{self.preset or 'none'}-p{self.protocol or 'x'}-"
                         f"h{self.harness_major or 'x'}")

    @property
    def title(self) -> str:
        """``Preset quick · protocol 1 · harness 0.x``."""
        preset = f"Preset {self.preset}" if self.preset else "No preset (custom configuration)"
        protocol = self.protocol if self.protocol is not None else "?"
        harness = f"{self.harness_major}.x" if self.harness_major is not None else "?"
        return f"{preset} · protocol {protocol} · harness {harness}"

    @property
    def ranked(self) -> bool:
        return self.preset not in UNRANKED_PRESETS

    @property
    def unranked_reason(self) -> str:
        return UNRANKED_PRESETS.get(self.preset or "", "")


def setup_of(run: SiteRun | Mapping[str, Any]) -> Setup:
    """The setup of a run (a :class:`SiteRun` or a run row)."""
    row = run.run if isinstance(run, SiteRun) else run
    protocol = row.get("protocol_version")
    return Setup(row.get("preset") or None, None if protocol is None else str(protocol),
                 _major(row.get("harness_version")))


def reference_setup(sequence: str) -> Setup:
    """The setup a sequence page leads with: ``quick`` on a synthetic twin, ``paper`` on real
    data, at this harness's protocol and major version."""
    preset = "quick" if sequence.startswith("synthetic-") else "paper"
    return Setup(preset, PROTOCOL_VERSION, _major(uncle_bench.__version__))


@dataclass
class SetupSection:
    """One section of a sequence page: a setup and its runs (any status)."""

    setup: Setup
    runs: list[SiteRun]
    reference: bool = False


def _order(setup: Setup) -> tuple:
    preset = setup.preset
    rank = (_PRESET_ORDER.index(preset) if preset in _PRESET_ORDER
            else len(_PRESET_ORDER) if preset is not None else len(_PRESET_ORDER) + 1)
    return (not setup.ranked, rank, preset or "", str(setup.protocol), str(setup.harness_major))


def setup_sections(runs: Sequence[SiteRun], sequence: str) -> list[SetupSection]:
    """The sections of ``sequence``'s page: the reference setup first (also when it has no
    runs), then every other setup with runs (ranked presets before unranked ones)."""
    mine = [r for r in runs if r.sequence == sequence]
    reference = reference_setup(sequence)
    by_setup: dict[Setup, list[SiteRun]] = {reference: []}
    for run in mine:
        by_setup.setdefault(setup_of(run), []).append(run)
    others = sorted((s for s in by_setup if s != reference), key=_order)
    return ([SetupSection(reference, by_setup[reference], True)]
            + [SetupSection(s, by_setup[s]) for s in others])
