"""Each fast path computes what the straightforward one computes (float32 tolerance).

* Fisher pass: ``vmap`` with the recorded host values (:mod:`uncle_bench.ops.host`) against the
  per-sample loop (``backend="loop"``: one backward per sample, the reference), for the two
  models whose forward leaves torch (scaffold-unet, VOICED) on random inputs.
* The host tape itself: replay returns the recorded values, and a forward pass that calls
  ``host_value`` a different number of times on replay is an error, not a silent mix-up.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from tests import fake_datasets
from tests.test_strategies import make_ctx
from uncle_bench.ops.host import host_value, host_values_replayed, recording, replaying
from uncle_bench.ops.importance import compute_fisher
from uncle_bench_plugins.models import build_voiced
from uncle_bench_plugins.models.scaffold_unet import build_scaffold_unet


def _perturbed(model, seed=1, scale=0.05):
    """Random non-zero weights everywhere (scaffold-unet's head starts at zero, which would zero
    every other gradient)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))
    return model


def _model(name):
    torch.manual_seed(0)
    if name == "scaffold-unet":
        return _perturbed(build_scaffold_unet("indoor", width=4, levels=2))
    return _perturbed(build_voiced("indoor"), scale=0.002)


@pytest.mark.parametrize("name", ["scaffold-unet", "voiced"])
def test_vmap_fisher_with_host_values_equals_the_per_sample_loop(name):
    model = _model(name)
    data = [fake_datasets.FakeA(None, {"num_train": 4})]
    ctx = make_ctx(model, data, 1, batch_size=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback to the loop
        fast, info = compute_fisher(model, data[0], ctx, backend="auto")
    assert info["backend"] == "vmap"
    ref, ref_info = compute_fisher(model, data[0], ctx, backend="loop")
    assert ref_info["backend"] == "loop"
    assert set(fast) == set(ref)
    nonzero = 0
    for key in ref:
        scale = ref[key].abs().max()
        torch.testing.assert_close(fast[key], ref[key], rtol=1e-3, atol=1e-5 * float(scale) + 1e-12)
        nonzero += int(scale > 0)
    assert nonzero >= len(ref) // 2  # the comparison is not between zeros


def test_host_tape_records_and_replays_in_order():
    calls = []

    def compute(v):
        calls.append(v)
        return torch.full((2, 1), float(v))

    with recording() as tape:
        a = host_value(lambda: compute(1))
        b = host_value(lambda: compute(2))
    assert calls == [1, 2] and len(tape.values) == 2
    with replaying([b, a]):
        assert host_values_replayed()
        assert host_value(lambda: compute(3)).flatten().tolist() == [2.0, 2.0]
        assert host_value(lambda: compute(4), like=a).flatten().tolist() == [1.0, 1.0]
    assert calls == [1, 2]  # nothing recomputed on replay
    assert not host_values_replayed()
    assert host_value(lambda: compute(5)).flatten().tolist() == [5.0, 5.0]  # no tape: computed


def test_host_tape_mismatches_are_errors():
    value = torch.zeros(2, 1)
    with pytest.raises(RuntimeError, match="only 1 were recorded"):
        with replaying([value]):
            host_value(lambda: value)
            host_value(lambda: value)
    with pytest.raises(RuntimeError, match="only 0 replayed"):
        with replaying([value]):
            pass
    with pytest.raises(RuntimeError, match="shape"):
        with replaying([value]):
            host_value(lambda: value, like=torch.zeros(3, 1))
