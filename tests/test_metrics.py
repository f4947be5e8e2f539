"""Average Forgetting, Average Performance and SPTO against hand computations."""

import math

import numpy as np
import pytest

from uncle_bench.evaluation.cl_metrics import (
    LOWER_IS_BETTER,
    average_forgetting,
    average_performance,
    plasticity,
    spto,
    stability,
    summarize,
)

# rows = after stage k, columns = dataset j; the upper triangle must be ignored
A2 = [[100.0, 999.0], [150.0, 80.0]]
A3 = [
    [200.0, 7.0, 7.0],
    [300.0, 100.0, 7.0],
    [250.0, 120.0, 50.0],
]


def test_2x2_by_hand():
    # one forgetting pair: (150 - 100) / 100 = 0.5 -> 2/(2*1) * 0.5 = 50 %
    assert average_forgetting(A2) == pytest.approx(50.0)
    # (100 + 150 + 80) * 2 / (2*3) = 110
    assert average_performance(A2) == pytest.approx(110.0)
    # S = mean(150, 80) = 115, P = mean(100, 80) = 90, SPTO = 2*115*90/205
    assert stability(A2) == pytest.approx(115.0)
    assert plasticity(A2) == pytest.approx(90.0)
    assert spto(A2) == pytest.approx(2 * 115 * 90 / 205)


def test_3x3_by_hand():
    pairs = [(300 - 200) / 200, (250 - 200) / 200, (120 - 100) / 100]  # 0.5, 0.25, 0.2
    assert average_forgetting(A3) == pytest.approx(100 * sum(pairs) * 2 / 6)  # 31.666...
    assert average_performance(A3) == pytest.approx((200 + 300 + 100 + 250 + 120 + 50) * 2 / 12)
    s = (250 + 120 + 50) / 3
    p = (200 + 100 + 50) / 3
    assert spto(A3) == pytest.approx(2 * s * p / (s + p))


def test_upper_triangle_is_ignored_and_nan_there_is_fine():
    B = np.array(A3)
    B[0, 1:] = np.nan
    B[1, 2] = np.nan
    assert summarize(B) == summarize(A3)


def test_no_forgetting_is_zero_and_improvement_is_negative():
    same = [[10.0, 0], [10.0, 20.0]]
    assert average_forgetting(same) == 0.0
    better = [[10.0, 0], [5.0, 20.0]]
    assert average_forgetting(better) == pytest.approx(-50.0)


def test_errors():
    with pytest.raises(ValueError, match="square"):
        average_performance([[1.0, 2.0]])
    with pytest.raises(ValueError, match="at least two"):
        average_forgetting([[1.0]])
    with pytest.raises(ValueError, match=r"a_1\^2"):
        average_performance([[1.0, 0.0], [math.nan, 1.0]])
    assert math.isnan(summarize([[3.0]])["average_forgetting_pct"])


def test_every_error_metric_declares_lower_is_better():
    assert set(LOWER_IS_BETTER) == {"mae", "rmse", "imae", "irmse"}
    assert all(LOWER_IS_BETTER.values())
