"""The reference board's grid as the demo reads it (uncle_bench.reporting.reference_board)."""

from __future__ import annotations

import pytest

from uncle_bench.engine.config import ConfigError
from uncle_bench.engine.demo import demo_grid, threads_per_worker
from uncle_bench.reporting.reference_board import (
    reference_bundles_dir,
    reference_grid_path,
    reference_strategy_params,
)

GRID = """
preset: quick
models: [scaffold-unet]
strategies:
  - finetune
  - {name: ewc, params: {lambda_ewc: 100}}
  - {name: lwf, grid: {lambda_lwf: [0.1, 0.5]}}
  - {name: ancl, params: {lambda_ewc: 1, lambda_aux: 0.5}}
  - {name: ancl, params: {lambda_ewc: 9, lambda_aux: 4}}
sequences: [synthetic-nyu_v2-scannet-void]
seeds: [0, 1, 2]
"""


def test_the_board_files_are_package_data_of_the_leaderboard_package():
    assert reference_grid_path().name == "reference.yaml"
    assert reference_grid_path().parent == reference_bundles_dir().parent
    assert reference_bundles_dir().is_dir()


def test_fixed_params_of_strategies_listed_once_are_taken(tmp_path):
    path = tmp_path / "reference.yaml"
    path.write_text(GRID)
    # a grid axis (lwf) and a strategy listed twice (ancl) give no single setting
    assert reference_strategy_params(model="scaffold-unet", preset="quick", path=path) == {
        "ewc": {"lambda_ewc": 100}}
    assert reference_strategy_params(model="scaffold-unet", preset="smoke", path=path) == {}
    assert reference_strategy_params(model="kbnet", preset="quick", path=path) == {}
    assert reference_strategy_params(model="scaffold-unet", preset="quick",
                                     path=tmp_path / "absent.yaml") == {}


def test_a_broken_board_grid_names_the_file(tmp_path):
    path = tmp_path / "reference.yaml"
    path.write_text("preset: quick\nmodels: []\n")
    with pytest.raises(ConfigError, match="reference.yaml"):
        reference_strategy_params(model="scaffold-unet", preset="quick", path=path)


def test_the_demo_runs_one_thread_per_worker_by_default():
    kwargs = dict(model="scaffold-unet", sequence="synthetic-nyu_v2-scannet-void", preset="smoke",
                  strategies=["finetune", "ewc"], seed=0, workers=2)
    assert demo_grid(**kwargs).num_threads == 1
    assert demo_grid(**kwargs, threads=3).num_threads == 3
    assert demo_grid(**kwargs, threads=None).num_threads == threads_per_worker(2)
    with pytest.raises(ValueError, match="threads"):
        demo_grid(**kwargs, threads=0)


def test_the_committed_board_grid_gives_the_demo_the_selected_strengths():
    params = reference_strategy_params(model="scaffold-unet", preset="quick")
    assert set(params) == {"ewc", "lwf", "ancl"}
    assert params["ewc"] == {"lambda_ewc": 10000}
    assert params["ancl"] == {"lambda_ewc": 10000, "lambda_aux": 5000}


def test_the_board_uses_the_values_selected_across_the_two_selection_sequences():
    """leaderboard/selection/selection.csv (``report --table selection`` of the selection runs)
    picks one value per strategy over both sequences (rows ``A + B``); the board's grid and the
    demo use exactly those."""
    import csv
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "leaderboard" / "selection"
    rows = list(csv.DictReader((root / "selection.csv").open()))
    across = {r["strategy"]: r["params"] for r in rows
              if " + " in r["sequence"] and r["selected"] == "True"}
    assert set(across) == {"ewc", "lwf", "ancl"}
    assert {r["sequence"] for r in rows if " + " in r["sequence"]} == {
        "synthetic-kitti-waymo-vkitti + synthetic-nyu_v2-scannet-void"}
    board = reference_strategy_params(model="scaffold-unet", preset="quick")
    for strategy, label in across.items():
        assert ",".join(f"{k}={v}" for k, v in sorted(board[strategy].items())) == label
    # the selection runs are committed as custom bundles (their preset changed eval.validation)
    bundles = sorted((root / "bundles").glob("*.json"))
    assert len(bundles) == 16
    runs = [run for b in bundles for run in json.loads(b.read_text())["runs"]]
    assert {r["preset"] for r in runs} == {None}
    assert {r["config"]["eval"]["validation"] for r in runs} == {32}
