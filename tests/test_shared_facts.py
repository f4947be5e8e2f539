"""One source for each shared fact: metric specs, rows -> matrix, seed aggregation, optimizer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uncle_bench.api import EvalProtocol
from uncle_bench.engine.config import TrainConfig
from uncle_bench.engine.optim import adam, lr_at_step, make_optimizer, total_steps
from uncle_bench.evaluation import cl_metrics
from uncle_bench.evaluation.aggregate import aggregate_seeds
from uncle_bench.evaluation.errors import error_metrics
from uncle_bench.evaluation.specs import LOWER_IS_BETTER, METRIC_SPECS, METRICS, UNITS, spec
from uncle_bench.reporting.tables import seed_table, summary_table
from uncle_bench.results.matrix import datasets_of, result_matrices, result_matrix


def test_metric_specs_are_the_metrics_evaluation_computes():
    gt = np.full((1, 4, 4), 2.0)
    pred = np.full((1, 4, 4), 2.5)
    scores = error_metrics(pred, gt, EvalProtocol(0.1, 10.0))
    assert set(scores) >= set(METRICS)
    assert METRICS == ("mae", "rmse", "imae", "irmse")
    assert UNITS == {"mae": "mm", "rmse": "mm", "imae": "1/km", "irmse": "1/km"}
    assert cl_metrics.LOWER_IS_BETTER is LOWER_IS_BETTER
    assert all(m.lower_is_better for m in METRIC_SPECS)
    assert spec("imae").label == "iMAE" and spec("mae").format(500.0) == "500.00"
    with pytest.raises(KeyError, match="unknown metric 'mse'.*mae, rmse"):
        spec("mse")


def _rows(values: dict[tuple[int, str], float], metric="mae"):
    names = ["a", "b"]
    return [
        {"stage": k, "eval_dataset": d, "eval_index": names.index(d) + 1, "metric": metric,
         "value": v}
        for (k, d), v in values.items()
    ]


def test_result_matrix_places_each_row_and_leaves_missing_cells_nan():
    rows = _rows({(0, "a"): 9.0, (1, "a"): 1.0, (1, "b"): 2.0, (2, "a"): 3.0})
    M = result_matrix(rows, "mae")
    assert M.shape == (3, 2)
    assert M[0, 0] == 9.0 and M[1, 0] == 1.0 and M[1, 1] == 2.0 and M[2, 0] == 3.0
    assert math.isnan(M[0, 1]) and math.isnan(M[2, 1])
    assert datasets_of(list(reversed(rows))) == ["a", "b"]  # sequence order, not row order
    assert set(result_matrices(rows)) == set(METRICS)
    assert np.isnan(result_matrices(rows)["rmse"]).all()


def test_seed_aggregate_is_mean_and_sample_sd_without_nan():
    agg = aggregate_seeds([1.0, 2.0, 3.0, math.nan])
    assert agg.mean == 2.0 and agg.sd == pytest.approx(1.0) and agg.n == 3 and agg.missing == 1
    assert agg.format() == "2.00±1.00"
    assert aggregate_seeds([5.0]).format() == "5.00" and math.isnan(aggregate_seeds([5.0]).sd)
    assert aggregate_seeds([]).format() == "nan"


def _run_rows(run_id, seed, a11, a21):
    base = {"run_id": run_id, "model": "m", "strategy": "s", "sequence": "q", "seed": seed,
            "train_dataset": None, "unit": "mm"}
    cells = {(1, "a"): a11, (1, "b"): 5.0, (2, "a"): a21, (2, "b"): 4.0}
    return [{**base, **r} for r in _rows(cells)]


def test_seed_table_aggregates_the_per_run_summaries():
    rows = _run_rows("r0", 0, 1.0, 2.0) + _run_rows("r1", 1, 1.0, 3.0)
    per_run = summary_table(rows)
    mae = per_run[per_run["metric"] == "mae"]
    assert list(mae["average_forgetting_pct"]) == [100.0, 200.0]
    assert list(mae["missing"]) == ["", ""]
    rmse = per_run[per_run["metric"] == "rmse"]  # no rmse rows: every needed cell is missing
    assert list(rmse["missing"]) == ["a_1^1 a_1^2 a_2^2"] * 2
    assert rmse["average_performance"].isna().all()
    table = seed_table(rows)
    assert len(table) == 4
    row = table[table["metric"] == "mae"].iloc[0]
    assert row["seeds"] == 2
    assert row["average_forgetting_pct"] == 150.0
    assert row["average_forgetting_pct_sd"] == pytest.approx(math.sqrt(5000.0))


def test_one_optimizer_builder_and_lr_schedule():
    train = TrainConfig(unit="epochs", schedule=[{"lr": 1e-3, "until": 2}, {"lr": 5e-4, "until": 4}])
    assert [lr_at_step(train, s, steps_per_epoch=3) for s in (0, 5, 6, 11, 99)] == [
        1e-3, 1e-3, 5e-4, 5e-4, 5e-4]
    assert total_steps(train, 3) == 12
    steps = TrainConfig(unit="steps", schedule=[{"lr": 1e-3, "until": 2}, {"lr": 5e-4, "until": 4}])
    assert [lr_at_step(steps, s, 100) for s in (0, 1, 2)] == [1e-3, 1e-3, 5e-4]
    p = torch.nn.Parameter(torch.zeros(2))
    opt = adam([p], 2e-4)
    assert isinstance(opt, torch.optim.Adam) and opt.param_groups[0]["lr"] == 2e-4

    class Two(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.d, self.p = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)

        def depth_parameters(self):
            return list(self.d.parameters())

        def pose_parameters(self):
            return list(self.p.parameters())

    wd = TrainConfig(weight_decay_depth=0.1, weight_decay_pose=0.0)
    groups = make_optimizer(Two(), wd).param_groups
    assert [g["name"] for g in groups] == ["depth", "pose"]
    assert [g["weight_decay"] for g in groups] == [0.1, 0.0]
