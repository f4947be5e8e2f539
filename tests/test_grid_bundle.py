"""A sweep grid's results as bundles, one per sequence (uncle_bench.engine.grid_bundle)."""

from __future__ import annotations

import pytest
import yaml

from uncle_bench.core.registry import PluginError
from uncle_bench.engine.executors import LocalExecutor
from uncle_bench.engine.grid_bundle import export_grid_bundles
from uncle_bench.engine.sweep import load_grid, load_sweep_registry, plan_sweep, run_sweep
from uncle_bench.results.bundle import load_bundle

GRID = {
    "registry": "submit_registry:registry",
    "models": ["tiny"],
    "strategies": ["finetune"],
    "sequences": ["tiny-3"],
    "seeds": [0],
    "num_threads": 1,
    "config": {
        "train": {"unit": "steps", "schedule": [{"lr": 1.0e-3, "until": 2}], "batch_size": 4,
                  "crop": "dataset", "log_every": 2, "pose": "dataset"},
        "loss": {"w_smoothness": 0.1},
        "device": "cpu",
    },
}


def _plan(tmp_path, name, **changes):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({**GRID, **changes}))
    grid = load_grid(path)
    return plan_sweep(grid), load_sweep_registry(grid.registry)


@pytest.mark.slow
def test_a_finished_sequence_is_one_bundle_and_an_unfinished_one_is_skipped(tmp_path):
    plan, registry = _plan(tmp_path, "one")
    db = str(tmp_path / "r.sqlite")
    result = run_sweep(plan, executor=LocalExecutor(1, 1), db_url=db, workdir=tmp_path / "w",
                       registry=registry)
    assert result.ok
    out = export_grid_bundles(plan, db, tmp_path / "bundles", registry=registry)
    assert list(out.written) == ["tiny-3"] and out.skipped == {}
    bundle = load_bundle(out.written["tiny-3"])
    assert [r["run_id"] for r in bundle.runs] == [plan.cells[0].run_id]
    assert bundle.payload["plugin"]["distribution"] == "uncle-bench"
    assert out.written["tiny-3"].name.startswith("uncle-bench-")
    # the same results make the same file
    again = export_grid_bundles(plan, db, tmp_path / "again", registry=registry)
    assert again.written["tiny-3"].read_bytes() == out.written["tiny-3"].read_bytes()
    # seed 1 never ran: the sequence is skipped, naming the missing cell
    two, _ = _plan(tmp_path, "two", seeds=[0, 1])
    partial = export_grid_bundles(two, db, tmp_path / "partial", registry=registry)
    assert partial.written == {}
    assert "1 of 2 cells not complete" in partial.skipped["tiny-3"]
    assert "seed1" in partial.skipped["tiny-3"]


def test_strategies_of_several_distributions_are_refused(tmp_path):
    plan, registry = _plan(tmp_path, "mixed", strategies=["finetune", "mas"])
    with pytest.raises(PluginError, match="several distributions"):
        export_grid_bundles(plan, str(tmp_path / "none.sqlite"), tmp_path, registry=registry)


def test_a_grid_that_changes_its_presets_settings_runs_custom_cells(tmp_path):
    """``preset`` + ``set`` items that change a value setting (``eval.validation``) make custom
    cells (preset null), as the bundle rules call them, every value kept; a free setting
    (``train.log_every``) keeps the label."""
    from uncle_bench.engine.config import preset_changes

    base = {"models": ["scaffold-unet"], "strategies": ["finetune"], "seeds": [0],
            "sequences": ["synthetic-nyu_v2-scannet-void"], "preset": "smoke"}
    (tmp_path / "plain.yaml").write_text(yaml.safe_dump(base))
    (tmp_path / "free.yaml").write_text(yaml.safe_dump({**base, "set": ["train.log_every=7"]}))
    (tmp_path / "val.yaml").write_text(yaml.safe_dump({**base, "set": ["eval.validation=2"]}))
    [plain] = plan_sweep(load_grid(tmp_path / "plain.yaml")).cells
    [free] = plan_sweep(load_grid(tmp_path / "free.yaml")).cells
    [val] = plan_sweep(load_grid(tmp_path / "val.yaml")).cells
    assert plain.config.preset == "smoke" and free.config.preset == "smoke"
    assert val.config.preset is None and val.config.eval.validation == 2
    assert val.config.train == plain.config.train  # the preset's values, without its name
    assert preset_changes(val.config) == []
    labelled = val.config.model_copy(update={"preset": "smoke"})
    assert preset_changes(labelled) == ["eval.validation = 2 (smoke: not set)"]
