"""Each fast path computes what the straightforward one computes (float32 tolerance).

* Fisher pass: ``vmap`` with the recorded host values (:mod:`uncle_bench.ops.host`) against the
  per-sample loop (``backend="loop"``: one backward per sample, the reference), for the two
  models whose forward leaves torch (scaffold-unet, VOICED) on random inputs.
* The host tape itself: replay returns the recorded values, and a forward pass that calls
  ``host_value`` a different number of times on replay is an error, not a silent mix-up.
* KBNet: the doubling sparse-to-dense pools equal ``max_pool2d`` bit for bit; the stride-2
  convolutions with the faster input gradient (``fast_backward``) have the stock forward and
  weight gradient bit for bit and the stock input gradient to float32 rounding, alone and in a
  whole training step of the model; the decoder's up-sampling and convolution at the low
  resolution (``fast_decoder``) and the KB blocks' fused convolution on the even pixels
  (``fast_fused``) equal the stock paths to float32 rounding, forward and gradients, alone (odd
  sizes included, and a decoder block whose size is not doubled falls back) and in whole
  training steps, each option alone and all three together.
* VOICED and FusionNet: the VGG encoders on the fast path (stride-2 input gradients) and the
  decoders (up-sampling and convolution at the low resolution) against the exact path, odd sizes
  included, and whole training steps on the default fast path against the exact one.
* scaffold-unet's scaffold cache: a forward pass that reads its scaffolds from the cache equals
  one that computes them (bit for bit), in depth and in gradients.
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


@pytest.mark.slow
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


def test_scaffold_unet_cached_scaffolds_change_no_value():
    g = torch.Generator().manual_seed(3)
    image = torch.rand(3, 3, 16, 24, generator=g)
    sparse = (1.0 + 20.0 * torch.rand(3, 1, 16, 24, generator=g)) * (
        torch.rand(3, 1, 16, 24, generator=g) < 0.2)
    validity = (sparse > 0).float()
    K = torch.tensor([[20.0, 0, 12], [0, 20.0, 8], [0, 0, 1]]).expand(3, 3, 3)
    results = {}
    for mb in (0.0, 64.0):
        torch.manual_seed(0)
        model = _perturbed(build_scaffold_unet("outdoor", width=4, levels=2, scaffold_cache_mb=mb))
        for _ in range(2):  # with the cache, the second pass reads all three maps from it
            model.zero_grad()
            depth = model.forward_depth(image, sparse, validity, K)
            depth.mean().backward()
        results[mb] = (depth.detach(), [p.grad.clone() for p in model.depth_net.parameters()])
        assert model.scaffold_cache.hits == (3 if mb else 0)
    assert torch.equal(results[0.0][0], results[64.0][0])
    for a, b in zip(results[0.0][1], results[64.0][1]):
        assert torch.equal(a, b)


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


# ------------------------------------------------------------------------------------------------
# KBNet: the sparse-to-dense pools and the KB layers' fused 1x1 stride-2 convolution
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(2, 1, 48, 64), (1, 1, 7, 9), (3, 2, 33, 5)])
@pytest.mark.parametrize("sizes", [(15, 17), (23, 27, 29), (5, 7, 9, 11, 13), (3,)])
def test_kbnet_doubling_pools_equal_max_pool2d(shape, sizes):
    from uncle_bench_plugins.models.kernels import max_pools_same

    g = torch.Generator().manual_seed(0)
    x = torch.randn(shape, generator=g)
    x[torch.rand(shape, generator=g) < 0.7] = -999.0  # the min pools' empty-pixel marker
    fast = max_pools_same(x, sizes)
    assert len(fast) == len(sizes)
    for k, pooled in zip(sizes, fast):
        assert torch.equal(pooled, torch.nn.functional.max_pool2d(x, k, stride=1, padding=k // 2))


def _out_and_grads(conv, x, weight, seed):
    """``conv(x, weight)``, and the gradients of x and weight for a random output gradient."""
    x.grad = weight.grad = None
    out = conv(x, weight)
    out.backward(torch.randn(out.shape, generator=torch.Generator().manual_seed(seed)))
    return out.detach(), x.grad.clone(), weight.grad.clone()


def _against_stock_stride2(conv, shape, out_channels, kernel, padding, seed):
    """Random ``x`` (``shape``) and ``weight``, then ``_out_and_grads`` of ``conv`` and of the stock
    stride-2 ``conv2d`` with ``padding``, under the same output gradient."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(shape, generator=g, requires_grad=True)
    weight = torch.randn(out_channels, shape[1], kernel, kernel, generator=g, requires_grad=True)
    fast = _out_and_grads(conv, x, weight, seed + 1)
    stock = _out_and_grads(
        lambda a, w: torch.nn.functional.conv2d(a, w, stride=2, padding=padding), x, weight, seed + 1)
    return x, weight, fast, stock


@pytest.mark.parametrize("shape", [(2, 51, 48, 64), (2, 99, 24, 32), (1, 7, 13, 9)])
def test_kbnet_stride2_pointwise_conv_equals_the_stock_convolution(shape):
    from uncle_bench_plugins.models.kernels import stride2_pointwise_conv

    x, weight, (out, gx, gw), (ref_out, ref_gx, ref_gw) = _against_stock_stride2(
        stride2_pointwise_conv, shape, 16, 1, padding=0, seed=1)
    assert torch.equal(out, ref_out)  # the forward is the stock convolution
    assert torch.equal(gw, ref_gw)  # so is the weight gradient
    torch.testing.assert_close(gx, ref_gx, rtol=1e-5, atol=1e-6)
    assert torch.equal(gx[:, :, 1::2] == 0, ref_gx[:, :, 1::2] == 0)
    assert float(ref_gx.abs().max()) > 0
    with torch.no_grad():  # no gradient: the plain convolution
        assert torch.equal(stride2_pointwise_conv(x, weight), ref_out)


@pytest.mark.parametrize("shape", [(2, 19, 48, 64), (2, 8, 13, 9), (1, 5, 6, 7)])
def test_kbnet_stride2_conv3x3_equals_the_stock_convolution(shape):
    from uncle_bench_plugins.models.kernels import stride2_conv3x3

    _, _, (out, gx, gw), (ref_out, ref_gx, ref_gw) = _against_stock_stride2(
        stride2_conv3x3, shape, 12, 3, padding=1, seed=3)
    assert torch.equal(out, ref_out) and torch.equal(gw, ref_gw)
    torch.testing.assert_close(gx, ref_gx, rtol=1e-5, atol=1e-5)
    assert float(ref_gx.abs().max()) > 0


@pytest.mark.parametrize("shape,out_channels", [((2, 64, 21, 26), 1), ((1, 5, 7, 9), 12),
                                                ((2, 32, 13, 1), 2)])
def test_conv3x3_input_gradient_as_a_forward_convolution_equals_the_stock_one(shape, out_channels):
    """A stride-1 3x3 convolution whose input gradient is the forward convolution of the flipped
    kernel (the fast path of the decoders' convolutions and heads): the stock forward and weight
    gradient bit for bit, the input gradient to float32 rounding, odd sizes included."""
    from uncle_bench_plugins.models.kernels import conv3x3

    g = torch.Generator().manual_seed(4)
    x = torch.randn(shape, generator=g, requires_grad=True)
    weight = torch.randn(out_channels, shape[1], 3, 3, generator=g, requires_grad=True)
    out, gx, gw = _out_and_grads(conv3x3, x, weight, 5)
    ref_out, ref_gx, ref_gw = _out_and_grads(
        lambda a, w: torch.nn.functional.conv2d(a, w, padding=1), x, weight, 5)
    assert torch.equal(out, ref_out) and torch.equal(gw, ref_gw)
    assert float(ref_gx.abs().max()) > 0
    torch.testing.assert_close(gx, ref_gx, rtol=1e-5, atol=1e-5 * float(ref_gx.abs().max()))


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["indoor", "outdoor"])
def test_kbnet_fast_backward_step_equals_the_stock_backward(setting):
    """One training step's loss and gradients with ``fast_backward`` on and off (the default):
    the same forward (bit for bit), the same gradients to float32 rounding."""
    from tests.test_official_losses import make_batch
    from uncle_bench.ops.losses import LossWeights, unsupervised_loss
    from uncle_bench_plugins.models import build_kbnet

    results = []
    for fast in (True, False):
        torch.manual_seed(0)
        model = build_kbnet(setting, fast_backward=fast)
        model.train()
        batch = make_batch(setting, masked=False)
        total, _, depth = unsupervised_loss(model, batch, LossWeights(variant="official"))
        total.backward()
        results.append((total.detach(), depth.detach(),
                        {n: p.grad for n, p in model.named_parameters() if p.grad is not None}))
    (t1, d1, g1), (t2, d2, g2) = results
    assert torch.equal(t1, t2) and torch.equal(d1, d2)
    assert set(g1) == set(g2) and len(g1) > 50
    for name in g2:
        scale = float(g2[name].abs().max())
        torch.testing.assert_close(g1[name], g2[name], rtol=1e-4, atol=1e-5 * scale + 1e-12,
                                   msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize("shape", [(2, 16, 13, 16), (1, 5, 7, 9), (2, 3, 1, 1)])
def test_kbnet_upsample2x_conv3x3_equals_the_stock_path(shape):
    """The decoder's up-sampling and first convolution at the low resolution (``fast_decoder``):
    forward and both gradients equal nearest 2x up-sampling then a 3x3 convolution to float32
    rounding."""
    from uncle_bench_plugins.models.kernels import upsample2x_conv3x3

    g = torch.Generator().manual_seed(5)
    x = torch.randn(shape, generator=g, requires_grad=True)
    weight = torch.randn(6, shape[1], 3, 3, generator=g, requires_grad=True)

    def stock(a, w):
        up = torch.nn.functional.interpolate(a, scale_factor=2, mode="nearest")
        return torch.nn.functional.conv2d(up, w, padding=1)

    out, gx, gw = _out_and_grads(upsample2x_conv3x3, x, weight, 6)
    ref_out, ref_gx, ref_gw = _out_and_grads(stock, x, weight, 6)
    assert out.shape == ref_out.shape == (shape[0], 6, 2 * shape[2], 2 * shape[3])
    for got, ref in ((out, ref_out), (gx, ref_gx), (gw, ref_gw)):
        assert float(ref.abs().max()) > 0
        torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


def _kbnet_step(setting, batch, **options):
    """Loss, depth and parameter gradients of one training step of a seeded KBNet."""
    return _paper_step("kbnet", setting, batch, **options)


def _assert_steps_close(fast, exact, min_gradients):
    """Two training steps (``_paper_step``) on different paths: loss, depth and every parameter
    gradient equal to float32 rounding, and not all gradients bit for bit (another path)."""
    (t1, d1, g1), (t2, d2, g2) = fast, exact
    torch.testing.assert_close(t1, t2, rtol=1e-5, atol=0)
    torch.testing.assert_close(d1, d2, rtol=1e-5, atol=1e-6 * float(d2.abs().max()))
    assert set(g1) == set(g2) and len(g1) > min_gradients
    for key in g2:
        scale = float(g2[key].abs().max())
        torch.testing.assert_close(g1[key], g2[key], rtol=1e-4, atol=1e-5 * scale + 1e-12,
                                   msg=lambda m, k=key: f"{k}: {m}")
    assert not all(torch.equal(g1[k], g2[k]) for k in g2)


@pytest.mark.parametrize("shape", [(2, 13, 9), (1, 8, 12)])
@pytest.mark.parametrize("first", [True, False])
def test_kbnet_fast_fused_block_equals_the_stock_block(shape, first):
    """A KB block with ``fast_fused`` (the fused 1x1 stride-2 convolution and the depth projection
    on the even pixels only) against the stock block, odd and even sizes, with and without the
    previous fused features: the three outputs and the gradients of every input and weight equal
    to float32 rounding."""
    from uncle_bench_plugins.models.kbnet import CalibratedBackprojectionBlock

    n, h, w = shape
    g = torch.Generator().manual_seed(8)
    torch.manual_seed(0)
    block = CalibratedBackprojectionBlock(6, 5, 6 if first else 10, 7, 9, 11)
    inputs = [torch.randn(n, 6, h, w, generator=g), torch.randn(n, 5, h, w, generator=g),
              torch.randn(n, 3, h, w, generator=g),
              None if first else torch.randn(n, 4, h, w, generator=g)]
    for t in inputs:
        if t is not None:
            t.requires_grad_(True)
    results = []
    for fast in (True, False):
        outs = block(*inputs, fast_fused=fast)
        seeds = [torch.randn(o.shape, generator=torch.Generator().manual_seed(i))
                 for i, o in enumerate(outs)]
        wrt = [t for t in inputs if t is not None] + list(block.parameters())
        grads = torch.autograd.grad(outs, wrt, seeds, allow_unused=True)
        results.append(([o.detach() for o in outs], grads))
    (o1, g1), (o2, g2) = results
    assert o1[2].shape == o2[2].shape == (n, 11, (h + 1) // 2, (w + 1) // 2)
    for got, ref in zip(o1 + list(g1), o2 + list(g2)):
        assert (got is None) == (ref is None)
        if ref is not None:
            torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))
    assert all(float(gr.abs().max()) > 0 for gr in g2[:3])  # image, depth, coordinates


EXACT_TRAINING = {"paths": {"train": "exact"}}


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["indoor", "outdoor"])
@pytest.mark.parametrize("options", [{"fast_decoder": True, **EXACT_TRAINING},
                                     {"fast_fused": True, **EXACT_TRAINING},
                                     {}])
def test_kbnet_fast_decoder_and_fused_steps_equal_the_exact_path(setting, options):
    """A whole training step with ``fast_decoder`` or ``fast_fused`` alone (forced on, on the
    exact path), and on the default fast path (all three), against the exact path: loss, depth and
    every gradient equal to float32 rounding."""
    from tests.test_official_losses import make_batch

    batch = make_batch(setting, masked=False)
    _assert_steps_close(_kbnet_step(setting, batch, **options),
                        _kbnet_step(setting, batch, **EXACT_TRAINING), min_gradients=50)


def test_kbnet_fast_decoder_falls_back_where_the_size_is_not_doubled():
    """At 48 x 64 the deepest features are 2 x 2 and the next level 3 x 4 (not twice as tall):
    that block up-samples with ``F.interpolate``, the others at the low resolution; the depth
    equals the default's to float32 rounding."""
    from uncle_bench_plugins.models import build_kbnet

    g = torch.Generator().manual_seed(7)
    n, h, w = 2, 48, 64
    image = torch.rand(n, 3, h, w, generator=g)
    sparse = torch.where(torch.rand(n, 1, h, w, generator=g) < 0.05,
                         torch.rand(n, 1, h, w, generator=g) * 8.0 + 0.2, torch.zeros(n, 1, h, w))
    k = torch.tensor([[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]]).repeat(n, 1, 1)
    depths = []
    for fast in (True, False):
        torch.manual_seed(0)
        model = build_kbnet("indoor", fast_decoder=fast).eval()  # the decoder kernel forced
        with torch.no_grad():
            depths.append(model.forward_depth(image, sparse, (sparse > 0).float(), k))
    torch.testing.assert_close(depths[0], depths[1], rtol=1e-5, atol=1e-6 * float(depths[1].max()))
    assert float(depths[1].std()) > 0


# ------------------------------------------------------------------------------------------------
# VOICED and FusionNet: the VGG encoders' stride-2 input gradients, the decoders' up-sampling
# ------------------------------------------------------------------------------------------------


def _fast_and_exact(module, inputs, call):
    """``call(module, *inputs, fast)`` for ``fast`` True and False: the output and the gradients
    of every input that requires one and of every parameter, for one seeded output gradient."""
    results = []
    for fast in (True, False):
        out = call(module, *inputs, fast)
        seed = torch.randn(out.shape, generator=torch.Generator().manual_seed(9))
        wrt = [t for t in inputs if isinstance(t, torch.Tensor) and t.requires_grad]
        wrt += list(module.parameters())
        results.append((out.detach(), torch.autograd.grad(out, wrt, seed)))
    return results


def _assert_equal_to_rounding(got, ref):
    assert got.shape == ref.shape
    assert float(ref.abs().max()) > 0
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


@pytest.mark.parametrize("layers", [8, 11])
@pytest.mark.parametrize("shape", [(2, 3, 48, 64), (1, 2, 37, 45), (2, 3, 19, 23)])
def test_vgg_encoder_fast_path_equals_the_exact_one(layers, shape):
    """The fast VGG encoder (stride-2 3x3 input gradients on the parity kernels): the latent and
    skips bit for bit (the forward is the stock convolution), the input and weight gradients to
    float32 rounding, odd sizes included."""
    from uncle_bench_plugins.models.vgg import VGGEncoder

    torch.manual_seed(0)
    encoder = VGGEncoder(layers, shape[1], (8, 12, 16, 20, 24))
    x = torch.randn(shape, generator=torch.Generator().manual_seed(1), requires_grad=True)

    def call(enc, a, fast):
        latent, skips = enc(a, fast=fast)
        return torch.cat([latent.flatten(1)] + [s.flatten(1) for s in skips], dim=1)

    (out, grads), (ref_out, ref_grads) = _fast_and_exact(encoder, [x], call)
    assert torch.equal(out, ref_out)
    assert len(grads) == len(ref_grads) == 1 + len(list(encoder.parameters()))
    for got, ref in zip(grads, ref_grads):
        _assert_equal_to_rounding(got, ref)
    assert not torch.equal(grads[0], ref_grads[0])  # the input gradient took another kernel


@pytest.mark.parametrize("decoder_kind", ["voiced", "multiscale"])
@pytest.mark.parametrize("size", [(48, 64), (52, 76), (37, 45)])
def test_decoder_fast_path_equals_the_exact_one(decoder_kind, size):
    """The decoders with each 2x up-sampling and its convolution at the low resolution: output
    and every gradient (latent, skips, weights) equal to float32 rounding; at odd sizes the blocks
    whose target is not twice their input up-sample as on the exact path."""
    from uncle_bench_plugins.models.decoders import MultiScaleDecoder, VOICEDDecoder

    g = torch.Generator().manual_seed(2)
    n, (h, w) = 2, size
    sizes = [(h, w)]
    for _ in range(5):
        sizes.append(((sizes[-1][0] + 1) // 2, (sizes[-1][1] + 1) // 2))
    skip_channels = (7, 6, 5, 4)  # 1/16 ... 1/2, deepest first
    skips = [torch.randn(n, c, *sizes[4 - i], generator=g, requires_grad=True)
             for i, c in enumerate(skip_channels)][::-1]  # encoder order: 1/2 first
    latent = torch.randn(n, 9, *sizes[5], generator=g, requires_grad=True)
    torch.manual_seed(0)
    if decoder_kind == "voiced":
        decoder = VOICEDDecoder(9, skip_channels, (8, 8, 6, 6), 1)
    else:
        decoder = MultiScaleDecoder(9, list(skip_channels) + [0], (8, 8, 6, 6, 4), 2)

    def call(dec, lat, *rest):
        *skip_list, fast = rest
        return dec(lat, skip_list, (h, w), fast=fast)

    (out, grads), (ref_out, ref_grads) = _fast_and_exact(decoder, [latent, *skips], call)
    _assert_equal_to_rounding(out, ref_out)
    for got, ref in zip(grads, ref_grads):
        _assert_equal_to_rounding(got, ref)
    assert not torch.equal(out, ref_out)  # at least one block took the low-resolution kernel


def _paper_step(name, setting, batch, dtype=torch.float32, **options):
    """Loss, depth and parameter gradients of one training step of a seeded paper model (its
    parameters in ``dtype``)."""
    from uncle_bench.ops.losses import LossWeights, unsupervised_loss
    from uncle_bench_plugins.models import build_fusionnet, build_kbnet

    builders = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = builders[name](setting, **options).to(dtype)
        model.train()
        total, _, depth = unsupervised_loss(model, batch, LossWeights(variant="official"))
    total.backward()
    return total.detach(), depth.detach(), {
        n: p.grad for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("setting", ["indoor", "outdoor"])
def test_fusionnet_fast_training_step_equals_the_exact_path(setting):
    """A whole training step on the default (fast) training path against one forced onto the
    exact path: loss, depth and every parameter gradient equal to float32 rounding, not bit for
    bit."""
    from tests.test_official_losses import make_batch

    batch = make_batch(setting, masked=False)
    _assert_steps_close(_paper_step("fusionnet", setting, batch),
                        _paper_step("fusionnet", setting, batch, **EXACT_TRAINING),
                        min_gradients=40)


def _in_float64(batch):
    import dataclasses

    return dataclasses.replace(batch, **{
        f.name: getattr(batch, f.name).double() for f in dataclasses.fields(batch)
        if isinstance(getattr(batch, f.name), torch.Tensor)
        and getattr(batch, f.name).is_floating_point()})


def _worst_error(grads, ref):
    """The largest gradient error against ``ref``, relative to each tensor's largest magnitude."""
    return max(float((grads[k].double() - ref[k]).abs().max() / ref[k].abs().max()) for k in ref)


@pytest.mark.parametrize("setting", ["indoor", "outdoor"])
def test_voiced_fast_training_step_computes_the_exact_function(setting):
    """VOICED's fast path (channels-last on the CPU) computes the exact path's function: in
    float64 the two steps agree to 1e-9 (loss, depth, every gradient). In float32 its gradients
    are as close to the float64 ones as the exact path's own are (within 2x of the exact path's
    worst error, a few 1e-3 of a tensor's largest magnitude for the ill-conditioned pose
    gradients): oneDNN's channels-last kernels are about ten times less accurate per convolution
    than its blocked NCHW ones (1.4e-6 to 2.9e-6 relative against float64, against 2e-7 to
    3e-7), so the float32 fast path is not held to the exact one's bits."""
    from tests.test_official_losses import make_batch

    batch = make_batch(setting, masked=False)
    wide = _in_float64(batch)
    t_fast, d_fast, g_fast = _paper_step("voiced", setting, wide, torch.float64)
    t_ref, d_ref, g_ref = _paper_step("voiced", setting, wide, torch.float64, **EXACT_TRAINING)
    torch.testing.assert_close(t_fast, t_ref, rtol=1e-12, atol=0)
    torch.testing.assert_close(d_fast, d_ref, rtol=1e-12, atol=1e-12)
    assert set(g_fast) == set(g_ref) and len(g_ref) > 40
    assert _worst_error(g_fast, g_ref) < 1e-9

    t32_fast, d32_fast, g32_fast = _paper_step("voiced", setting, batch)
    t32_exact, d32_exact, g32_exact = _paper_step("voiced", setting, batch, **EXACT_TRAINING)
    torch.testing.assert_close(t32_fast, t32_exact, rtol=1e-5, atol=0)
    torch.testing.assert_close(d32_fast, d32_exact, rtol=1e-5,
                               atol=1e-6 * float(d32_exact.abs().max()))
    exact_error = _worst_error(g32_exact, g_ref)
    assert _worst_error(g32_fast, g_ref) <= 2 * exact_error + 1e-4
    assert not all(torch.equal(g32_fast[k], g32_exact[k]) for k in g32_exact)


# ------------------------------------------------------------------------------------------------
# channels-last kernels (VOICED's fast path on the CPU)
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape, c_out, kernel, stride", [
    ((2, 5, 9, 11), 7, 3, 1),     # few input channels: channels-last weight gradient
    ((2, 6, 13, 10), 16, 7, 2),   # a pose network's first layer
    ((2, 48, 9, 12), 20, 3, 2),   # 48 input channels: NCHW weight gradient
    ((1, 64, 7, 5), 32, 1, 2),    # 1 x 1 stride 2
    ((2, 64, 6, 7), 1, 3, 1),     # one output channel: channels-last weight gradient
])
def test_channels_last_conv_equals_the_stock_convolution(shape, c_out, kernel, stride):
    """Forward and both gradients of :func:`channels_last_conv` equal ``F.conv2d``'s to float32
    rounding, on both sides of the weight-gradient rule, odd sizes included; the output and the
    input gradient are channels-last."""
    from uncle_bench_plugins.models.kernels import (
        _nchw_weight_grad_pays,
        channels_last_conv,
        to_channels_last,
    )

    g = torch.Generator().manual_seed(11)
    x = torch.randn(shape, generator=g)
    weight = torch.randn(c_out, shape[1], kernel, kernel, generator=g) * 0.1
    padding = kernel // 2
    xs = x.clone().requires_grad_(True)
    ws = weight.clone().requires_grad_(True)
    ref = torch.nn.functional.conv2d(xs, ws, stride=stride, padding=padding)
    upstream = torch.randn(ref.shape, generator=g)
    ref.backward(upstream)
    xc = to_channels_last(x).requires_grad_(True)
    wc = weight.clone().requires_grad_(True)
    out = channels_last_conv(xc, wc, stride, padding)
    out.backward(to_channels_last(upstream))
    for t in (out, xc.grad):  # one output channel is both layouts at once
        assert t.is_contiguous(memory_format=torch.channels_last)
    expect_nchw = shape[1] >= 48 and c_out >= 16
    assert _nchw_weight_grad_pays(xc, out, wc) == expect_nchw
    for got, want in ((out, ref), (xc.grad, xs.grad), (wc.grad, ws.grad)):
        torch.testing.assert_close(got, want, rtol=1e-5,
                                   atol=1e-5 * float(want.detach().abs().max()))
    torch.testing.assert_close(channels_last_conv(to_channels_last(x), weight, stride, padding),
                               ref.detach(), rtol=1e-5, atol=1e-5 * float(ref.abs().max()))


def test_the_nchw_weight_gradient_is_not_taken_for_operands_over_the_fresh_mapping_size():
    from uncle_bench_plugins.models.kernels import _FRESH_MAPPING_BYTES, _nchw_weight_grad_pays

    weight = torch.empty(64, 128, 3, 3)
    fits = torch.empty(1, 128, 128, 128)  # 8 MiB
    over = torch.empty(1, 128, 32 + 1, 2048)  # just over 32 MiB
    assert over.numel() * 4 > _FRESH_MAPPING_BYTES >= fits.numel() * 4
    assert _nchw_weight_grad_pays(fits, fits[:, :64], weight)
    assert not _nchw_weight_grad_pays(over, fits[:, :64], weight)


@pytest.mark.parametrize("shape", [(2, 16, 13, 16), (1, 5, 7, 9), (2, 64, 3, 5)])
def test_channels_last_upsample2x_conv3x3_equals_the_stock_path(shape):
    """The low-resolution up-sampling convolution of a channels-last input (parity-major
    channels, :class:`_ParityInterleaveChannelsLast`): forward and both gradients equal nearest
    2x up-sampling then a 3x3 convolution to float32 rounding; the output is channels-last."""
    from uncle_bench_plugins.models.kernels import (
        is_channels_last,
        to_channels_last,
        upsample2x_conv3x3,
    )

    g = torch.Generator().manual_seed(6)
    x = torch.randn(shape, generator=g)
    weight = torch.randn(6, shape[1], 3, 3, generator=g)
    xs, ws = x.clone().requires_grad_(True), weight.clone().requires_grad_(True)
    ref = torch.nn.functional.conv2d(
        torch.nn.functional.interpolate(xs, scale_factor=2, mode="nearest"), ws, padding=1)
    upstream = torch.randn(ref.shape, generator=g)
    ref.backward(upstream)
    xc, wc = to_channels_last(x).requires_grad_(True), weight.clone().requires_grad_(True)
    out = upsample2x_conv3x3(xc, wc)
    out.backward(upstream)  # an NCHW gradient is accepted too
    assert is_channels_last(out) and out.shape == ref.shape
    for got, want in ((out, ref), (xc.grad, xs.grad), (wc.grad, ws.grad)):
        torch.testing.assert_close(got, want, rtol=1e-5,
                                   atol=1e-5 * float(want.detach().abs().max()))


def test_voiced_runs_channels_last_on_the_fast_path_only():
    """In training on the default paths, VOICED's encoders and pose network compute channels-last
    (the fast kernels); in evaluation, and in training on ``paths.train=exact``, NCHW (the exact
    path); the depth is NCHW-contiguous either way."""
    from uncle_bench_plugins.models.kernels import is_channels_last

    image = torch.rand(2, 3, 64, 96)
    scaffold = torch.rand(2, 2, 64, 96)
    for options, training, expect in (({}, True, True), ({}, False, False),
                                      ({"paths": {"train": "exact"}}, True, False)):
        model = build_voiced("indoor", **options).train(training)
        with torch.set_grad_enabled(training):
            _, skips = model.depth_net.encode_image(image)
        seen = [is_channels_last(skips[1])]
        pose_seen = []
        pose_hook = model.pose_net.encoder[0].register_forward_hook(
            lambda _m, inputs, _o, seen=pose_seen: seen.append(is_channels_last(inputs[0])))
        with torch.set_grad_enabled(training):
            depth = model.depth_net(image, scaffold)
            model.pose_net(image, image)
        pose_hook.remove()
        assert seen == [expect] and pose_seen == [expect], (options, training)
        assert depth.is_contiguous() and depth.shape == (2, 1, 64, 96)


# ------------------------------------------------------------------------------------------------
# the shared loss's fast kernel: the SSIM's 3 x 3 means as separable box sums
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(2, 3, 418, 514), (1, 2, 5, 7), (3, 1, 3, 3), (1, 3, 34, 17)])
def test_box_mean3_equals_avg_pool2d_forward_and_backward(shape):
    import torch.nn.functional as F

    from uncle_bench.ops.box_filter import box_mean3

    x = torch.rand(shape, generator=torch.Generator().manual_seed(0), requires_grad=True)
    reference = F.avg_pool2d(x, 3, 1)
    fast = box_mean3(x)
    torch.testing.assert_close(fast, reference, rtol=1e-6, atol=1e-6)
    grad = torch.rand(reference.shape, generator=torch.Generator().manual_seed(1))
    (g_ref,) = torch.autograd.grad(reference, x, grad)
    (g_fast,) = torch.autograd.grad(box_mean3(x), x, grad)
    torch.testing.assert_close(g_fast, g_ref, rtol=1e-6, atol=1e-6)
    small = torch.rand(1, 1, 4, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(box_mean3, (small,))
    with pytest.raises(ValueError, match=r"at least 3 x 3 pixels, got \(2, 5\)"):
        box_mean3(torch.zeros(1, 1, 2, 5))


@pytest.mark.parametrize("padding", ["reflect", "valid_nearest"])
def test_the_fast_structure_loss_equals_the_stock_one(padding):
    from uncle_bench.ops.losses import structure_loss

    g = torch.Generator().manual_seed(2)
    target = torch.rand(2, 3, 21, 30, generator=g)
    recon = torch.rand(2, 3, 21, 30, generator=g, requires_grad=True)
    stock = structure_loss(target, recon, padding=padding)
    fast = structure_loss(target, recon, padding=padding, fast=True)
    assert fast.item() != 0.0
    torch.testing.assert_close(fast, stock, rtol=1e-6, atol=0.0)
    (g_stock,) = torch.autograd.grad(stock, recon)
    (g_fast,) = torch.autograd.grad(fast, recon)
    torch.testing.assert_close(g_fast, g_stock, rtol=1e-5, atol=1e-7)


def test_the_loss_takes_the_fast_ssim_only_on_a_fast_training_path(monkeypatch):
    """``unsupervised_loss`` asks the model (``fast_loss_kernels``): a paper model in training
    mode on its default (fast) path says yes; in eval mode, on ``paths.train=exact`` and for
    scaffold-unet (no fast path) the stock ``avg_pool2d`` runs."""
    from tests.test_official_losses import make_batch
    from uncle_bench.ops import losses
    from uncle_bench.ops.losses import LossWeights, unsupervised_loss
    from uncle_bench_plugins.models import build_kbnet

    calls = []
    real = losses.structure_loss
    monkeypatch.setattr(losses, "structure_loss",
                        lambda *a, **k: calls.append(k["fast"]) or real(*a, **k))
    batch = make_batch("indoor", masked=False)
    cases = [(build_kbnet("indoor"), True, [True, True]),
             (build_kbnet("indoor"), False, [False, False]),
             (build_kbnet("indoor", paths={"train": "exact"}), True, [False, False]),
             (build_scaffold_unet("indoor"), True, [False, False])]
    for model, training, expected in cases:
        calls.clear()
        model.train(training)
        with torch.no_grad():
            unsupervised_loss(model, batch, LossWeights(variant="official"))
        assert calls == expected, (type(model).__name__, training)
