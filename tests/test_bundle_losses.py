"""A bundle keeps a bounded number of loss read-outs per stage and term (a paper run logs ~10^5)."""

from uncle_bench.results.bundle import MAX_LOSS_POINTS, thin_losses


def _log(stage: int, name: str, n: int) -> list[dict]:
    return [{"stage": stage, "step": 10 * (i + 1), "name": name, "value": float(i)}
            for i in range(n)]


def test_short_loss_logs_are_kept_as_they_are():
    losses = _log(1, "photometric", 15) + _log(1, "total", 15) + _log(2, "total", 3)
    assert thin_losses(losses) == losses


def test_long_logs_keep_max_points_per_stage_and_term_with_first_and_last():
    losses = _log(1, "total", 30_000) + _log(1, "smoothness", 7) + _log(2, "total", 1001)
    kept = thin_losses(losses, max_points=100)
    by_key: dict = {}
    for loss in kept:
        by_key.setdefault((loss["stage"], loss["name"]), []).append(loss["step"])
    assert len(by_key[(1, "total")]) == 100
    assert len(by_key[(2, "total")]) == 100
    assert by_key[(1, "smoothness")] == [10 * (i + 1) for i in range(7)]
    assert by_key[(1, "total")][0] == 10 and by_key[(1, "total")][-1] == 300_000
    assert by_key[(2, "total")][-1] == 10_010
    steps = by_key[(1, "total")]
    assert steps == sorted(steps) and len(set(steps)) == 100
    gaps = [b - a for a, b in zip(steps, steps[1:])]
    assert max(gaps) - min(gaps) <= 10  # evenly spaced, to one read-out
    assert len(thin_losses(_log(1, "total", 10**5))) == MAX_LOSS_POINTS
