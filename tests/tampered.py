"""Tampered bundles, made the way a hostile submitter would make them.

Each maker starts from a committed, valid smoke bundle (``tests/fixtures/bundles``), edits it,
recomputes every ``config_hash`` it touched and the ``content_hash`` through the project's own
functions (so the hash check alone cannot catch it), and writes the result to a path. The tests
of the bundle trust model assert that each one is refused (or, for ``verify --rerun``, not
reported as reproduced).
"""

from __future__ import annotations

import copy
import json
import uuid
from pathlib import Path
from typing import Any, Callable

FIXTURES = Path(__file__).parent / "fixtures" / "bundles"
#: the example MAS plugin's smoke bundle: one run, scaffold-unet on the indoor twins, seed 0
MAS_SMOKE = FIXTURES / "mas-smoke.json"
#: the built-in strategies' smoke bundle (six runs)
BUILTIN_SMOKE = FIXTURES / "builtin-smoke.json"


def load(path: Path = MAS_SMOKE) -> dict[str, Any]:
    return json.loads(Path(path).read_text(encoding="utf-8"))


def rehash_config(run: dict[str, Any]) -> None:
    """Set ``run["config_hash"]`` to the hash of its (edited) config, as the harness computes it."""
    from uncle_bench.engine.config import RunConfig

    run["config_hash"] = RunConfig.model_validate(run["config"]).hash()


def seal(payload: dict[str, Any]) -> dict[str, Any]:
    """Recompute ``content_hash`` (the project's own function)."""
    from uncle_bench.results.bundle import content_hash

    payload["content_hash"] = content_hash(payload)
    return payload


def write(payload: dict[str, Any], path: Path, *, sealed: bool = True) -> Path:
    """Write ``payload`` (sealed unless told otherwise) as a bundle file; returns ``path``."""
    if sealed:
        seal(payload)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, sort_keys=True, indent=1, allow_nan=True) + "\n",
                    encoding="utf-8")
    return path


def tampered(path: Path, edit: Callable[[dict[str, Any]], Any], *,
             base: Path = MAS_SMOKE) -> Path:
    """``base`` edited in place by ``edit(payload)``, every config rehashed, sealed, written."""
    payload = load(base)
    edit(payload)
    for run in payload.get("runs", []):
        if isinstance(run, dict) and isinstance(run.get("config"), dict):
            try:
                rehash_config(run)
            except Exception:  # noqa: BLE001 - an edit that makes the config invalid on purpose
                pass
    return write(payload, path)


# --------------------------------------------------------------------------------------------
# The edits of the hostile probes
# --------------------------------------------------------------------------------------------


def set_preset(preset: str | None) -> Callable[[dict[str, Any]], None]:
    """The bundle claims another preset (in ``requested``, the run and its config) and halves
    every MAE."""
    def edit(payload: dict[str, Any]) -> None:
        payload["requested"]["preset"] = preset
        for run in payload["runs"]:
            run["preset"] = preset
            run["config"]["preset"] = preset
            for row in run["rows"]:
                if row["metric"] == "mae":
                    row["value"] = row["value"] / 2
    return edit


def halve_mae(payload: dict[str, Any]) -> None:
    for run in payload["runs"]:
        for row in run["rows"]:
            if row["metric"] == "mae":
                row["value"] = row["value"] / 2


def copy_as_seeds(seeds: tuple[int, ...] = (0, 1, 2), *,
                  relabel_config: bool = False) -> Callable[[dict[str, Any]], None]:
    """One seed-0 run copied as ``seeds`` with new run ids (its config relabelled too when
    ``relabel_config``)."""
    def edit(payload: dict[str, Any]) -> None:
        base = payload["runs"][0]
        runs = []
        for seed in seeds:
            run = copy.deepcopy(base)
            run["run_id"] = str(uuid.UUID(int=seed + 1))
            run["seed"] = seed
            if relabel_config:
                run["config"]["seed"] = seed
            runs.append(run)
        payload["runs"] = runs
        payload["requested"]["seeds"] = list(seeds)
    return edit


def set_run_field(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(payload: dict[str, Any]) -> None:
        for run in payload["runs"]:
            run[key] = value
    return edit


def set_dataset_root(root: str, dataset: str = "synthetic-nyu_v2") -> Callable[[dict], None]:
    def edit(payload: dict[str, Any]) -> None:
        for run in payload["runs"]:
            run["config"]["data"]["datasets"][dataset] = {"root": root}
    return edit


def nested_config(depth: int = 800) -> Callable[[dict[str, Any]], None]:
    """A list nested ``depth`` deep inside the first run's strategy params."""
    def edit(payload: dict[str, Any]) -> None:
        value: Any = 0
        for _ in range(depth):
            value = [value]
        payload["runs"][0]["config"]["strategy"]["params"]["deep"] = value
    return edit


def set_rows(metric: str | None, value: float) -> Callable[[dict[str, Any]], None]:
    """Every row of ``metric`` (all rows when ``None``) set to ``value``."""
    def edit(payload: dict[str, Any]) -> None:
        for run in payload["runs"]:
            for row in run["rows"]:
                if metric is None or row["metric"] == metric:
                    row["value"] = value
    return edit


def first_row(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(payload: dict[str, Any]) -> None:
        payload["runs"][0]["rows"][0][key] = value
    return edit


def only_strategy(name: str) -> Callable[[dict[str, Any]], None]:
    """Only the run of strategy ``name`` kept (requested and the plugin block say so too): a
    valid one-run bundle."""
    def edit(payload: dict[str, Any]) -> None:
        payload["runs"] = [r for r in payload["runs"] if r["strategy"] == name]
        payload["requested"]["strategies"] = [name]
        payload["plugin"]["strategies"] = [s for s in payload["plugin"]["strategies"]
                                           if s["name"] == name]
    return edit


_REQUESTED = {"model": "models", "strategy": "strategies", "sequence": "sequences",
              "seed": "seeds"}


def relabel(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Every run's ``key`` label (model, strategy, sequence or seed) set to ``value``, and
    ``requested`` (for a strategy also the plugin block and the run's plugins record) with it,
    so that only the label against the config can tell; the config is left as it was."""
    def edit(payload: dict[str, Any]) -> None:
        for run in payload["runs"]:
            old = run[key]
            run[key] = value
            for record in run["plugins"]:
                if key in ("model", "strategy") and record["name"] == old:
                    record["name"] = value
        payload["requested"][_REQUESTED[key]] = [value]
        if key == "strategy":
            for s in payload["plugin"]["strategies"]:
                s["name"] = value
    return edit


def set_config(dotted: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Every run's config field ``dotted`` (``"model.checkpoint"``) set to ``value``."""
    def edit(payload: dict[str, Any]) -> None:
        for run in payload["runs"]:
            *parents, last = dotted.split(".")
            node = run["config"]
            for part in parents:
                node = node.setdefault(part, {})
            node[last] = value
    return edit


def as_preset(preset: str) -> Callable[[dict[str, Any]], None]:
    """Every run's config replaced by the config ``preset`` builds for its cell, the preset
    labels with it (a consistent bundle whose values are still the smoke run's)."""
    def edit(payload: dict[str, Any]) -> None:
        from uncle_bench.engine.config import build_config

        payload["requested"]["preset"] = preset
        for run in payload["runs"]:
            cell = {"model": {"name": run["model"]}, "strategy": run["config"]["strategy"],
                    "sequence": run["sequence"], "seed": run["seed"]}
            run["config"] = build_config(preset=preset, overrides=cell).model_dump(mode="json")
            run["preset"] = preset
    return edit


def claimed_by(distribution: str, version: str) -> Callable[[dict[str, Any]], None]:
    """The bundle's plugin (and each run's record of its strategy) set to ``distribution``
    ``version``: another plugin's cells claimed as this one's."""
    def edit(payload: dict[str, Any]) -> None:
        payload["plugin"]["distribution"] = distribution
        payload["plugin"]["version"] = version
        for run in payload["runs"]:
            for record in run["plugins"]:
                if record["kind"] == "strategies":
                    record.update(distribution=distribution, version=version)
    return edit
