"""The end-of-run check: which stages did not beat the untrained model or the previous stage."""

import math

import numpy as np
import pytest

from uncle_bench.evaluation.stage_check import check_stages, stage_warnings

NAN = math.nan
DATASETS = ["synthetic-kitti", "synthetic-waymo", "synthetic-vkitti"]


def test_every_stage_learned_gives_no_line():
    M = [[500, 800, 2700], [450, 820, 2800], [470, 700, 2900], [480, 760, 2500]]
    assert stage_warnings(M, DATASETS) == []
    assert all(v.learned for v in check_stages(M, DATASETS))


def test_one_line_per_failed_stage_names_the_reference_it_missed():
    M = [
        [500, 800, 2700],
        [520, 820, 2800],  # stage 1 worse than untrained on kitti
        [530, 790, 2600],  # stage 2 beats both on waymo (790 < 800 untrained and < 820)
        [540, 780, 2650],  # stage 3: below untrained 2700, not below stage 2's 2600
    ]
    lines = stage_warnings(M, DATASETS)
    assert lines == [
        "stage 1 (synthetic-kitti) did not learn: MAE 520.00 mm, not below the untrained 500.00",
        "stage 3 (synthetic-vkitti) did not learn: MAE 2650.00 mm, not below stage 2's 2600.00",
    ]


def test_both_references_missed_and_other_metric_units():
    M = np.array([[1.0, 5.0], [0.9, 6.0], [0.8, 7.0]])
    (line,) = stage_warnings(M, ["a", "b"], metric="imae")
    assert line == "stage 2 (b) did not learn: iMAE 7.00 1/km, not below the untrained 5.00 nor stage 1's 6.00"


def test_without_an_untrained_row_only_the_previous_stage_counts():
    M = [[NAN, NAN], [3.0, 4.0], [3.5, 3.9]]
    assert stage_warnings(M, ["a", "b"]) == []
    M = [[NAN, NAN], [3.0, 4.0], [3.5, 4.0]]
    assert stage_warnings(M, ["a", "b"]) == [
        "stage 2 (b) did not learn: MAE 4.00 mm, not below stage 1's 4.00"
    ]


def test_wrong_shape_is_refused():
    with pytest.raises(ValueError, match=r"\(N\+1\) x N .* N = 3"):
        check_stages([[1, 2, 3]] * 3, DATASETS)
