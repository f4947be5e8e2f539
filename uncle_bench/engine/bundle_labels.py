"""A bundle's labels against its own configs, nothing run (:func:`check_bundle`).

A bundle is data from a stranger. Each label it shows (model, strategy, sequence, seed, preset,
threads, datasets, plugin) is believed only where the run's config, and the config's hash under
this harness, say the same. A run under a preset keeps every setting of that preset that can
change a value (train, loss, data and eval settings, model options; not ``train.log_every`` or
``data.num_workers``); a run that changes them is a custom run, preset null. Two runs that are
one run copied (the same config, or the same values or a stage key in common under two seeds)
are refused.
"""

from __future__ import annotations

import re
from typing import Any, Mapping, Sequence

from uncle_bench.core.registry import PluginError, Registries
from uncle_bench.engine.config import PRESETS, RunConfig, preset_changes
from uncle_bench.engine.sanitize import stored_config
from uncle_bench.results.bundle import Bundle, BundleError

__all__ = ["check_bundle", "run_label", "run_name"]

#: problems named in one error (the others counted)
_MAX_PROBLEMS = 6


def run_name(run: Mapping[str, Any]) -> str:
    """``scaffold-unet / mas / synthetic-nyu_v2-scannet-void / seed 0``."""
    return f"{run['model']} / {run['strategy']} / {run['sequence']} / seed {run['seed']}"


def run_label(run: Mapping[str, Any]) -> str:
    """``run ID (model / strategy / sequence / seed N)``."""
    return f"run {run['run_id']} ({run_name(run)})"


def _preset_problems(config: RunConfig) -> list[str]:
    """A preset that is not this harness's, or the settings of it that ``config`` changes."""
    preset = config.preset
    if preset is None:
        return []
    if preset not in PRESETS:
        return [f"field preset: {preset!r} is not a preset of this uncle-bench "
                f"({', '.join(PRESETS)})"]
    changed = preset_changes(config)
    if not changed:
        return []
    more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
    return [f"field preset: {preset!r}, but its config changes the preset's settings: "
            f"{', '.join(changed[:3])}{more} (a run that changes them has preset null)"]


def _thread_problems(run: Mapping[str, Any], config: RunConfig) -> list[str]:
    """``num_threads`` is what the run used: the config's when it sets one (the runner sets it
    before the run row is written), and the count its ``device`` line records."""
    used, out = run["num_threads"], []
    if config.num_threads is not None and used != config.num_threads:
        out.append(f"field num_threads: {used!r}, but its config sets num_threads "
                   f"{config.num_threads}")
    match = re.search(r"\b(\d+) threads?\)$", run["device"])
    if match and used != int(match.group(1)):
        out.append(f"field num_threads: {used!r}, but its device {run['device']!r} ran "
                   f"{match.group(1)} thread(s)")
    return out


def _dataset_problems(run: Mapping[str, Any], config: RunConfig,
                      registry: Registries) -> tuple[list[str], list[str]]:
    """(problems, the sequence's datasets as this registry names them)."""
    try:
        names = list(registry.sequence(config.sequence))
    except PluginError as exc:
        return [f"field sequence: {exc}"], list(run["datasets"])
    out = []
    if list(run["datasets"]) != names:
        out.append(f"field datasets: {run['datasets']}, but sequence {config.sequence!r} is "
                   f"{names}")
    for st in run["stages"]:
        k = st["stage"]
        if 1 <= k <= len(names) and st["train_dataset"] != names[k - 1]:
            out.append(f"field stages (stage {k}).train_dataset: {st['train_dataset']!r}, but "
                       f"stage {k} of {config.sequence} trains on {names[k - 1]!r}")
    return out, names


def _plugin_problems(run: Mapping[str, Any], config: RunConfig, names: list[str]) -> list[str]:
    """``plugins`` records exactly the config's model and strategy and the sequence's datasets
    (what :func:`~uncle_bench.engine.build.plugin_provenance` writes)."""
    expected = sorted([("models", config.model.name), ("strategies", config.strategy.name)]
                      + [("datasets", d) for d in names])
    recorded = sorted((str(p.get("kind")), str(p.get("name"))) for p in run["plugins"]
                      if isinstance(p, Mapping))
    if recorded != expected:
        return [f"field plugins: records {recorded}, but its config uses {expected}"]
    return []


def _label_problems(run: Mapping[str, Any], config: RunConfig, registry: Registries) -> list[str]:
    out = []
    digest = config.hash()
    if digest != run["config_hash"]:
        out.append(f"field config_hash: {run['config_hash'][:12]}, but its config hashes to "
                   f"{digest[:12]} under this uncle-bench (an edited config, or another harness)")
    for key, ours in (("model", config.model.name), ("strategy", config.strategy.name),
                      ("sequence", config.sequence), ("seed", config.seed),
                      ("preset", config.preset)):
        if run[key] != ours:
            out.append(f"field {key}: {run[key]!r}, but its config says {ours!r}")
    dataset_problems, names = _dataset_problems(run, config, registry)
    return (out + _preset_problems(config) + _thread_problems(run, config) + dataset_problems
            + _plugin_problems(run, config, names))


def _copies(runs: Sequence[Mapping[str, Any]], configs: Sequence[RunConfig]) -> list[str]:
    """Runs that are one run under two labels: the same config, or, under different seeds, the
    same values row for row or a stage key in common."""
    out = []
    by_hash: dict[str, Mapping[str, Any]] = {}
    for run, config in zip(runs, configs):
        first = by_hash.setdefault(config.hash(), run)
        if first is not run:
            out.append(f"{run_label(run)} has the config of {run_label(first)}: a copy")
    groups: dict[Any, list[tuple[Mapping[str, Any], int]]] = {}
    for run, config in zip(runs, configs):
        values = tuple(sorted((r["stage"], r["eval_index"], r["metric"], r["value"])
                              for r in run["rows"]))
        groups.setdefault(("values", values), []).append((run, config.seed))
        for st in run["stages"]:
            groups.setdefault(("stage key", st["stage_key"]), []).append((run, config.seed))
    for (what, _), members in groups.items():
        seeds = {seed for _, seed in members}
        if len(seeds) > 1:
            a, b = members[0][0], next(r for r, s in members if s != members[0][1])
            same = "the same values, row for row" if what == "values" else "a stage key"
            out.append(f"{run_label(a)} and {run_label(b)} have {same} under different "
                       "seeds: one run copied as another seed")
    return list(dict.fromkeys(out))


def check_bundle(bundle: Bundle, *, registry: Registries | None = None) -> None:
    """Check, without running anything, that every label of every run of ``bundle`` is its
    config's: the config is a valid RunConfig whose hash (under this harness) is
    ``config_hash``; ``model``, ``strategy``, ``sequence``, ``seed`` and ``preset`` are the
    config's, and the config keeps every setting of its preset; ``num_threads`` is the config's
    when it sets one, and the thread count of ``device``; ``datasets`` (and each stage's
    ``train_dataset``) are the sequence's as the registry names them; ``plugins`` records the
    config's model and strategy and the sequence's datasets. No two runs are copies (the same
    config; the same values or a stage key in common under different seeds).

    :raises BundleError: ``bundle FILE: run ID (labels): field NAME: ...``, every problem found.
    """
    from uncle_bench.core.loader import get_registry

    registry = registry or get_registry()
    problems: list[str] = []
    configs = []
    for run in bundle.runs:
        try:
            config = stored_config(run["config"])
        except ValueError as exc:
            raise BundleError(f"bundle {bundle.path}: {run_label(run)}: field config: "
                              f"{str(exc)[:300]}") from None
        configs.append(config)
        problems += [f"{run_label(run)}: {p}" for p in _label_problems(run, config, registry)]
    problems += _copies(bundle.runs, configs)
    if problems:
        more = (f"; and {len(problems) - _MAX_PROBLEMS} more" if len(problems) > _MAX_PROBLEMS
                else "")
        raise BundleError(f"bundle {bundle.path}: rejected: "
                          + "; ".join(problems[:_MAX_PROBLEMS]) + more)
