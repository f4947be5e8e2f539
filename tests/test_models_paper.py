"""The paper models (VOICED, FusionNet, KBNet) as built-in DepthModel plugins."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from scipy.interpolate import LinearNDInterpolator

from helpers import assert_same_outputs
from uncle_bench.api import Options, OptionsError, get_registry
from uncle_bench.interfaces import Batch, DatasetAdapter, EvalProtocol, EvalSample, TrainSample
from uncle_bench.ops.losses import unsupervised_loss
from uncle_bench.ops.scaffold import linear_interpolate
from uncle_bench.plugins import load_registry
from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced
from uncle_bench_plugins.models.fusionnet import ScaffNetInitWarning, local_scale_match
from uncle_bench_plugins.models.scaffnet import ScaffNet, load_scaffnet_weights, pretrain_scaffnet

BUILDERS = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}

# the untrained-prior warning comes when FusionNet's prior is first used; tests that care catch it
pytestmark = pytest.mark.filterwarnings(
    "ignore::uncle_bench_plugins.models.fusionnet.ScaffNetInitWarning"
)

# spec/official-code.md 2.7 (counted by instantiating the official classes)
OFFICIAL = {
    ("voiced", "indoor"): (10_041_200, 0, 1_587_776),
    ("voiced", "outdoor"): (10_041_200, 0, 1_587_776),
    ("fusionnet", "indoor"): (6_751_088, 2_870_960, 1_587_776),
    ("fusionnet", "outdoor"): (6_751_088, 2_870_960, 1_587_776),
    ("kbnet", "indoor"): (6_957_764, 0, 4_063_104),
    ("kbnet", "outdoor"): (6_957_780, 0, 4_063_104),
}

# Parameters that the official architectures create (and count) but never use, so they get no
# gradient: KBNet's last calibrated-backprojection image conv (level 5 reads the fused features)
# and the 1x1 shortcut convs of the ResNet pose net's identity blocks.
DEAD_PARAMETERS = {
    "kbnet": {
        "depth_net.encoder.kb.3.image_conv.0.conv.weight",
        *(f"pose_net.stages.{s}.1.shortcut.conv.weight" for s in range(4)),
    }
}


def build(name: str, setting: str = "indoor", **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScaffNetInitWarning)
        return BUILDERS[name](setting, **options)


def make_inputs(n, h, w, seed=0, density=0.05, far=7.0):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(n, 3, h, w, generator=g)
    sparse = torch.zeros(n, 1, h, w)
    mask = torch.rand(n, 1, h, w, generator=g) < density
    sparse[mask] = torch.rand(int(mask.sum()), generator=g) * (far - 0.5) + 0.5
    k = torch.tensor([[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]])
    return image, sparse, (sparse > 0).float(), k.repeat(n, 1, 1)


def make_batch(n, h, w, seed=0, still=False):
    image, sparse, validity, k = make_inputs(n, h, w, seed)
    if still:  # a smooth image, repeated: every warp reproduces it almost exactly
        ramp = torch.linspace(0.2, 0.8, w).view(1, 1, 1, w) * torch.linspace(0.5, 1.0, h).view(
            1, 1, h, 1
        )
        image = ramp.expand(n, 3, h, w).contiguous()
    g = torch.Generator().manual_seed(seed + 1)
    prev = image.clone() if still else torch.rand(n, 3, h, w, generator=g)
    nxt = image.clone() if still else torch.rand(n, 3, h, w, generator=g)
    return Batch(image, prev, nxt, sparse, validity, k)


# ------------------------------------------------------------------------------------------------
# registration, configuration, options
# ------------------------------------------------------------------------------------------------


def test_registered_as_builtin_models():
    registry = load_registry(strict=True)
    for name in BUILDERS:
        assert name in registry.names("models")
        assert registry.model(name) is BUILDERS[name]


@pytest.mark.parametrize("name,setting", sorted(OFFICIAL))
def test_parameter_counts_equal_official(name, setting):
    model = build(name, setting)
    info = model.describe()
    depth, frozen, pose = OFFICIAL[(name, setting)]
    assert info["depth_parameters"] == depth
    assert info["frozen_parameters"] == frozen
    assert info["pose_parameters"] == pose
    assert sum(p.numel() for p in model.depth_parameters()) == depth
    assert info["setting"] == setting and info["config"]


def test_describe_reports_configuration():
    kb_in, kb_out = build("kbnet", "indoor").describe(), build("kbnet", "outdoor").describe()
    assert kb_in["config"]["min_pool_sizes"] == [15, 17]
    assert kb_in["config"]["max_pool_sizes"] == [23, 27, 29]
    assert kb_out["config"]["min_pool_sizes"] == [5, 7, 9, 11, 13]
    assert kb_out["config"]["max_pool_sizes"] == [15, 17]
    assert kb_in["parameter_breakdown"]["sparse_to_dense_pool"] == 888
    assert kb_out["parameter_breakdown"]["sparse_to_dense_pool"] == 904
    assert (kb_in["min_depth"], kb_in["max_depth"]) == (0.1, 8.0)
    assert (kb_out["min_depth"], kb_out["max_depth"]) == (1.5, 100.0)
    fu = build("fusionnet", "indoor").describe()
    assert (fu["config"]["scaffnet"]["min_depth"], fu["config"]["scaffnet"]["max_depth"]) == (
        0.1,
        10.0,
    )
    fu = build("fusionnet", "outdoor").describe()
    assert (fu["config"]["scaffnet"]["min_depth"], fu["config"]["scaffnet"]["max_depth"]) == (
        1.5,
        80.0,
    )
    assert fu["parameter_breakdown"]["scaffnet_spatial_pyramid_pool"] == 176
    vo = build("voiced").describe()
    assert vo["parameter_breakdown"] == {
        "image_encoder": 5_187_600,
        "depth_encoder": 576_800,
        "decoder": 4_276_800,
        "pose_net": 1_587_776,
    }


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_unknown_option_names_model_and_key(name):
    header = rf"model '{name}': invalid model\.options:\n"
    with pytest.raises(OptionsError, match=header + r"  model\.options\.bogus_key: Extra inputs"):
        build(name, bogus_key=1)
    with pytest.raises(OptionsError, match=header + r"  model\.options\.min_depth: .*greater than 0"):
        build(name, min_depth=-1.0)
    with pytest.raises(OptionsError, match=header + r"  model\.options: .*min_depth 5\.0 must be <"):
        build(name, min_depth=5.0, max_depth=2.0)


@pytest.mark.parametrize("name", [*sorted(BUILDERS), "scaffold-unet"])
def test_factories_declare_their_options(name):
    factory = get_registry().model(name)
    assert issubclass(factory.Options, Options)
    assert {"min_depth", "max_depth"} <= {f["name"] for f in factory.Options.describe()}
    with pytest.raises(OptionsError, match=rf"model '{name}'.*\n  model\.options\.bogus_key: "):
        factory("indoor", bogus_key=1)  # the factory validates too, the same way


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_setting_argument_only(name):
    with pytest.raises(ValueError, match="setting"):
        build(name, "kitti_outdoor")
    model = build(name, "outdoor", min_depth=2.0, max_depth=50.0)
    assert (model.min_depth, model.max_depth) == (2.0, 50.0)


# ------------------------------------------------------------------------------------------------
# shapes and ranges
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(BUILDERS))
@pytest.mark.parametrize("setting,shape", [("indoor", (416, 512)), ("outdoor", (320, 768))])
def test_paper_crop_output(name, setting, shape):
    model = build(name, setting).eval()
    image, sparse, validity, k = make_inputs(
        1, *shape, density=0.007, far=7.0 if setting == "indoor" else 80.0
    )
    with torch.no_grad():
        depth = model.forward_depth(image, sparse, validity, k)
    assert depth.shape == (1, 1, *shape)
    lo, hi = model.prediction_range
    assert torch.isfinite(depth).all()
    assert depth.min() >= lo - 1e-6 and depth.max() <= hi + 1e-4


@pytest.mark.parametrize("name", sorted(BUILDERS))
@pytest.mark.parametrize("setting", ["indoor", "outdoor"])
@pytest.mark.parametrize("shape", [(37, 53), (48, 64), (48, 160)])
def test_odd_and_synthetic_sizes(name, setting, shape):
    model = build(name, setting).eval()
    image, sparse, validity, k = make_inputs(2, *shape)
    with torch.no_grad():
        depth = model.forward_depth(image, sparse, validity, k)
        pose = model.forward_pose(image, torch.flip(image, dims=[0]))
    assert depth.shape == (2, 1, *shape)
    lo, hi = model.prediction_range
    assert depth.min() >= lo - 1e-6 and depth.max() <= hi + 1e-4
    assert lo <= model.min_depth
    assert pose.shape == (2, 4, 4)
    assert torch.allclose(pose[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(2, 4))


def test_fusionnet_output_clamped_to_range():
    model = build("fusionnet", "indoor").eval()
    image, sparse, validity, k = make_inputs(2, 48, 64)
    with torch.no_grad():
        depth = model.forward_depth(image, sparse, validity, k)
    assert depth.min() >= model.min_depth and depth.max() <= model.max_depth


def test_no_sparse_points_is_finite():
    for name in BUILDERS:
        model = build(name).eval()
        image, sparse, validity, k = make_inputs(2, 48, 64, density=0.0)
        with torch.no_grad():
            assert torch.isfinite(model.forward_depth(image, sparse, validity, k)).all()


# ------------------------------------------------------------------------------------------------
# training: gradients, frozen prior, extra losses
# ------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_gradients_reach_every_trainable_parameter(name):
    torch.manual_seed(0)
    model = build(name, "indoor").train()
    total, terms, depth = unsupervised_loss(model, make_batch(2, 32, 48))
    total.backward()
    assert torch.isfinite(total)
    dead = DEAD_PARAMETERS.get(name, set())
    for pname, p in model.named_parameters():
        if not p.requires_grad:
            assert p.grad is None, pname
            continue
        if pname in dead:
            assert p.grad is None, f"{pname} is documented as unused but got a gradient"
            continue
        assert p.grad is not None, f"no gradient reached {pname}"
        assert torch.isfinite(p.grad).all(), pname
    assert model._pose_cache == []


@pytest.mark.slow
def test_scaffnet_is_frozen_and_stays_in_eval_mode():
    model = build("fusionnet").train()
    assert model.training and model.depth_net.training and not model.prior_net.training
    assert all(not p.requires_grad for p in model.prior_net.parameters())
    before = {k: v.clone() for k, v in model.prior_net.state_dict().items()}
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    total, _, _ = unsupervised_loss(model, make_batch(2, 32, 48))
    total.backward()
    optimizer.step()
    assert all(p.grad is None for p in model.prior_net.parameters())
    after = model.prior_net.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # incl. BN running statistics
    assert set(model.pose_parameters()).isdisjoint(model.depth_parameters())


def test_voiced_pose_consistency_term():
    model = build("voiced", w_pose=0.1).train()
    batch = make_batch(2, 32, 48)
    calls = []
    model.pose_net.register_forward_hook(lambda *args: calls.append(1))
    _, terms, _ = unsupervised_loss(model, batch)
    assert len(calls) == 4  # g_{t-1,t}, g_{t+1,t} (loss) + g_{t,t-1}, g_{t,t+1} (consistency)
    with torch.no_grad():
        eye = torch.eye(4)
        expected = sum(
            (
                (model.pose_net(batch.image, src) @ model.pose_net(src, batch.image) - eye) ** 2
            ).mean()
            for src in (batch.prev, batch.next)
        )
    assert terms["pose_consistency"].item() == pytest.approx(
        0.1 * expected.item(), rel=1e-4, abs=1e-12
    )
    assert (
        "pose_consistency" not in unsupervised_loss(build("voiced", w_pose=0.0).train(), batch)[1]
    )


def test_voiced_pose_consistency_uses_the_poses_the_loss_warped_with():
    """With ``train.pose = "dataset"`` both poses are the dataset's (``g`` and ``g^-1``): the term
    is 0 and the pose network gets no gradient, as from every other term."""
    model = build("voiced", w_pose=0.1).train()
    batch = make_batch(2, 32, 48)
    g = torch.eye(4).repeat(2, 1, 1)
    g[:, 0, 3] = 0.05
    batch.pose_prev, batch.pose_next = g, g.clone()
    calls = []
    model.pose_net.register_forward_hook(lambda *args: calls.append(1))
    total, terms, _ = unsupervised_loss(model, batch, pose_source="dataset")
    assert calls == [] and terms["pose_consistency"].item() == 0.0
    total.backward()
    assert all(p.grad is None for p in model.pose_parameters())
    # with the pose network, the batch's given poses play no part (the network's are used)
    _, terms, _ = unsupervised_loss(model, batch)
    assert len(calls) == 4 and terms["pose_consistency"].item() > 0


def test_fusionnet_prior_depth_term_gated_by_colour_loss():
    model = build("fusionnet").train()
    moving = make_batch(2, 32, 48)  # unrelated frames: colour loss ~1 > 0.3, term off
    _, terms, _ = unsupervised_loss(model, moving)
    assert terms["prior_depth"].item() == 0.0
    still = make_batch(2, 32, 48, still=True)  # identical frames: colour loss ~0, term on
    total, terms, _ = unsupervised_loss(model, still)
    assert terms["prior_depth"].item() > 0.0
    model.zero_grad()
    terms["prior_depth"].backward()
    assert model.depth_net.decoder.head.conv.weight.grad.abs().sum() > 0
    off = build("fusionnet", threshold_prior_depth=0.0).train()
    assert unsupervised_loss(off, still)[1]["prior_depth"].item() == 0.0


def test_local_scale_match():
    prior = torch.full((1, 1, 9, 9), 2.0)
    sparse = torch.zeros(1, 1, 9, 9)
    sparse[0, 0, 4, 4] = 3.0  # ratio 1.5, dilated 5x5
    sparse[0, 0, 0, 0] = 5.0  # ratio 2.5 > 2: dropped
    out = local_scale_match(prior, sparse)
    assert out[0, 0, 4, 4] == pytest.approx(3.0) and out[0, 0, 2, 6] == pytest.approx(3.0)
    assert out[0, 0, 8, 0] == pytest.approx(2.0) and out[0, 0, 0, 0] == pytest.approx(2.0)


def test_kbnet_intrinsics_scaling_modes_differ():
    torch.manual_seed(0)
    official = build("kbnet").eval()
    exact = build("kbnet", intrinsics_scaling="exact").eval()
    exact.load_state_dict(official.state_dict())
    image, sparse, validity, k = make_inputs(1, 48, 64)
    with torch.no_grad():
        a = official.forward_depth(image, sparse, validity, k)
        b = exact.forward_depth(image, sparse, validity, k)
    assert not torch.allclose(a, b)


def test_kbnet_uses_outlier_filtered_validity():
    model = build("kbnet").eval()
    image, sparse, validity, k = make_inputs(1, 48, 64)
    noisy = sparse.clone()
    noisy[0, 0, 20, 20] = 7.5  # a far point amid near ones is removed from the validity input
    noisy[0, 0, 20, 22] = 0.6
    with torch.no_grad():
        out = model.forward_depth(image, noisy, (noisy > 0).float(), k)
    assert torch.isfinite(out).all()


# ------------------------------------------------------------------------------------------------
# save / restore
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_save_restore_round_trip(name, tmp_path):
    torch.manual_seed(1)
    model = build(name, "outdoor").eval()
    for module in model.modules():  # non-trivial batch-norm statistics
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.normal_()
            module.running_var.uniform_(0.5, 2.0)
            module.num_batches_tracked.fill_(7)
    path = tmp_path / f"{name}.pt"
    model.save(str(path), extra={"stage": 1})
    torch.manual_seed(2)
    other = (
        build(name, "outdoor", scaffnet_seed=5) if name == "fusionnet" else build(name, "outdoor")
    )
    assert other.restore(str(path)) == {"stage": 1}
    other.eval()
    image, sparse, validity, k = make_inputs(2, 48, 64, far=60.0)
    assert_same_outputs(model, other, image, sparse, validity, k)
    with pytest.raises(ValueError, match="indoor"):
        build(name, "indoor").restore(str(path))


# ------------------------------------------------------------------------------------------------
# VOICED scaffolding
# ------------------------------------------------------------------------------------------------


def test_voiced_scaffold_is_delaunay_linear_interpolation_and_cached():
    model = build("voiced")
    _, sparse, validity, _ = make_inputs(3, 40, 56, density=0.03)
    scaffold = model.scaffold(sparse, validity)
    for i in range(3):
        z = sparse[i, 0].numpy()
        ys, xs = np.nonzero(z)
        interp = LinearNDInterpolator(
            np.stack([ys, xs], 1), z[ys, xs].astype(np.float64), fill_value=0.0
        )
        gy, gx = np.mgrid[0:40, 0:56]
        ref = interp(np.stack([gy.ravel(), gx.ravel()], 1)).reshape(40, 56)
        np.testing.assert_allclose(scaffold[i, 0].numpy(), ref, atol=1e-5)
    hits = model.scaffolder.hits
    again = model.scaffold(sparse, validity)
    assert torch.equal(again, scaffold) and model.scaffolder.hits == hits + 3
    # validity selects the points
    partial = validity.clone()
    partial[0] = 0
    assert model.scaffold(sparse, partial)[0].abs().sum() == 0
    uncached = build("voiced", scaffold_cache_mb=0)
    assert torch.equal(uncached.scaffold(sparse, validity), scaffold)
    assert len(uncached.scaffolder.cache) == 0


def test_voiced_scaffold_degenerate_inputs_fall_back_to_the_points():
    from uncle_bench_plugins.models.voiced import scaffold_map

    points = np.zeros((6, 8), np.float32)
    points[2, 1], points[2, 5], points[2, 7] = 1.0, 2.0, 3.0  # collinear
    assert np.array_equal(scaffold_map(points), points)
    assert np.array_equal(scaffold_map(points[:, :3]), points[:, :3])  # two points
    points[5, 0] = 4.0
    assert (scaffold_map(points) > 0).sum() > 4


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_deepcopy_gives_an_independent_equal_model(name):
    import copy

    model = build(name).eval()
    image, sparse, validity, k = make_inputs(2, 32, 48)
    with torch.no_grad():
        expected = model.forward_depth(image, sparse, validity, k)
        twin = copy.deepcopy(model)
        assert torch.equal(twin.forward_depth(image, sparse, validity, k), expected)
    next(twin.depth_net.parameters()).data.add_(1.0)
    with torch.no_grad():
        assert torch.equal(model.forward_depth(image, sparse, validity, k), expected)


def test_fast_linear_interpolate_matches_scipy():
    rng = np.random.default_rng(0)
    for trial in range(9):
        h, w = rng.integers(5, 48, 2)
        sparse = np.zeros((h, w), np.float32)
        if trial % 3 == 2:  # lattice: many co-circular quadruples
            sparse[::3, ::4] = rng.uniform(1, 5, sparse[::3, ::4].shape)
        else:
            n = int(rng.integers(3, max(4, h * w // 10)))
            sparse.flat[rng.choice(h * w, n, replace=False)] = rng.uniform(0.2, 90, n)
        ys, xs = np.nonzero(sparse)
        ref = LinearNDInterpolator(
            np.stack([ys, xs], 1), sparse[ys, xs].astype(np.float64), fill_value=0.0
        )
        gy, gx = np.mgrid[0:h, 0:w]
        expected = ref(np.stack([gy.ravel(), gx.ravel()], 1)).reshape(h, w)
        got = linear_interpolate(sparse, "zero")
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-4)
        assert ((got != 0) == (expected != 0)).all()


# ------------------------------------------------------------------------------------------------
# ScaffNet checkpoint and pre-training
# ------------------------------------------------------------------------------------------------


class _TinyDataset(DatasetAdapter):
    name = "tiny-synthetic"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0)

    def _frame(self, index):
        g = torch.Generator().manual_seed(index)
        gt = 1.0 + 3.0 * torch.rand(1, 1, 1, generator=g) + torch.linspace(0, 1, 32).view(1, 1, 32)
        gt = gt.expand(1, 24, 32).contiguous()
        mask = torch.rand(1, 24, 32, generator=g) < 0.1
        return torch.rand(3, 24, 32, generator=g), gt * mask, gt

    def num_train(self):
        return 4

    def train_sample(self, index):
        image, sparse, _ = self._frame(index)
        return TrainSample(image, image, image, sparse, torch.eye(3) * 20)

    def train_ground_truth(self, index):
        return self._frame(index)[2]

    def num_eval(self):
        return 2

    def eval_sample(self, index):
        image, sparse, gt = self._frame(100 + index)
        return EvalSample(image, sparse, torch.eye(3) * 20, gt)


def test_fusionnet_warns_when_an_untrained_scaffnet_is_first_used_and_seeds_it():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScaffNetInitWarning)  # not when built ...
        a = build_fusionnet("indoor")
        torch.manual_seed(123)  # the global RNG does not change the seeded prior
        b = build_fusionnet("indoor")
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.prior_net.state_dict().values(), b.prior_net.state_dict().values())
    )
    image, sparse, validity, k = make_inputs(1, 32, 48)
    with torch.no_grad():
        with pytest.warns(ScaffNetInitWarning, match="scaffnet_checkpoint"):  # ... when used
            a.eval().forward_depth(image, sparse, validity, k)
        with warnings.catch_warnings():
            warnings.simplefilter("error", ScaffNetInitWarning)  # once per model
            a.forward_depth(image, sparse, validity, k)


def _predict_inputs(tmp_path, h=32, w=48):
    import cv2

    rng = np.random.default_rng(0)
    rgb = rng.uniform(0, 255, (h, w, 3)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "image.png"), rgb)
    sparse = np.zeros((h, w), np.float32)
    sparse.flat[rng.choice(h * w, 60, replace=False)] = rng.uniform(0.5, 6, 60)
    np.save(tmp_path / "sparse.npy", sparse)
    np.save(tmp_path / "K.npy", np.array([[40.0, 0, w / 2], [0, 40.0, h / 2], [0, 0, 1]], np.float32))
    return tmp_path / "image.png", tmp_path / "sparse.npy", tmp_path / "K.npy"


def test_predict_on_an_imported_fusionnet_gives_no_untrained_prior_warning(tmp_path):
    """``uncle-bench predict`` builds the model and then restores the file: the prior it runs is
    the restored one, so the untrained-ScaffNet warning is wrong there (and is not given)."""
    from uncle_bench.engine.predict import predict_files
    from uncle_bench_plugins.models.official_import import (
        export_official_checkpoint,
        import_official_checkpoint,
    )

    inputs = _predict_inputs(tmp_path)
    export_official_checkpoint(build("fusionnet"), tmp_path / "fusionnet.pth", tmp_path / "pose.pth")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScaffNetInitWarning)
        imported = import_official_checkpoint(
            "fusionnet", [tmp_path / "fusionnet.pth", tmp_path / "pose.pth"], "indoor"
        )
        imported.save(str(tmp_path / "imported.pt"))
        net = build_fusionnet("indoor")  # what predict does: build, restore, predict
        assert net.restore(str(tmp_path / "imported.pt")) == {}
        predict_files(net, *inputs, tmp_path / "out.npy")
    assert "official FusionNet checkpoint" in net.describe()["config"]["scaffnet"]["weights"]
    # a saved model whose prior *is* the seeded initialisation is still warned about
    build("fusionnet").save(str(tmp_path / "untrained.pt"))
    again = build("fusionnet")
    again.restore(str(tmp_path / "untrained.pt"))
    with pytest.warns(ScaffNetInitWarning):
        predict_files(again, *inputs, None)


def test_pretrain_scaffnet_and_load_into_fusionnet(tmp_path):
    out = tmp_path / "scaffnet.pt"
    summary = pretrain_scaffnet(
        [_TinyDataset()], steps=3, batch_size=2, lr=1e-3, seed=0, device="cpu", out_path=out
    )
    assert out.is_file() and summary["setting"] == "indoor" and summary["steps"] == 3
    assert summary["datasets"][0]["split"] == "train"
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScaffNetInitWarning)  # no warning with a checkpoint
        model = build_fusionnet("indoor", scaffnet_checkpoint=str(out))
    reference = ScaffNet(0.1, 10.0)
    load_scaffnet_weights(reference, out)
    assert all(
        torch.equal(x, y)
        for x, y in zip(reference.state_dict().values(), model.prior_net.state_dict().values())
    )
    assert str(out) in model.describe()["config"]["scaffnet"]["weights"]
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        build_fusionnet("indoor", scaffnet_checkpoint=str(tmp_path / "missing.pt"))


def test_pretrain_scaffnet_rejects_mixed_settings(tmp_path):
    class Outdoor(_TinyDataset):
        setting = "outdoor"

    with pytest.raises(ValueError, match="settings"):
        pretrain_scaffnet([_TinyDataset(), Outdoor()], 1, 1, 1e-3, 0, "cpu", tmp_path / "x.pt")


# ------------------------------------------------------------------------------------------------
# predict helper
# ------------------------------------------------------------------------------------------------


def test_predict_files_png_and_npy(tmp_path):
    import cv2

    from uncle_bench.engine.predict import PredictError, predict_files

    h, w = 40, 56
    rng = np.random.default_rng(0)
    rgb = (rng.uniform(0, 255, (h, w, 3))).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "image.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    sparse = np.zeros((h, w), np.float32)
    sparse.flat[rng.choice(h * w, 80, replace=False)] = rng.uniform(0.5, 6, 80)
    cv2.imwrite(str(tmp_path / "sparse.png"), np.round(sparse * 256).astype(np.uint16))
    k = np.array([[40.0, 0, 28], [0, 40.0, 20], [0, 0, 1]], np.float32)
    np.save(tmp_path / "K.npy", k)
    np.savetxt(tmp_path / "K.txt", k)
    model = build("kbnet", "indoor")
    depth = predict_files(
        model,
        tmp_path / "image.png",
        tmp_path / "sparse.png",
        tmp_path / "K.npy",
        tmp_path / "out.npy",
    )
    saved = np.load(tmp_path / "out.npy")
    assert saved.dtype == np.float32 and saved.shape == (h, w) and np.array_equal(saved, depth)
    # the same through the model API
    image = torch.from_numpy(rgb.astype(np.float32) / 255).permute(2, 0, 1)[None]
    z = torch.from_numpy(np.round(sparse * 256) / 256).float()[None, None]
    with torch.no_grad():
        expected = model.eval().forward_depth(image, z, (z > 0).float(), torch.from_numpy(k)[None])
    np.testing.assert_allclose(depth, expected[0, 0].numpy(), rtol=1e-5, atol=1e-6)
    predict_files(
        model,
        tmp_path / "image.png",
        tmp_path / "sparse.png",
        tmp_path / "K.txt",
        tmp_path / "out.png",
    )
    png = cv2.imread(str(tmp_path / "out.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.abs(png / 256.0 - depth).max() <= 0.5 / 256 + 1e-6
    # an official [t-1 | t | t+1] triplet is read as its middle frame
    cv2.imwrite(
        str(tmp_path / "triplet.png"),
        cv2.cvtColor(np.concatenate([rgb * 0, rgb, rgb * 0], 1), cv2.COLOR_RGB2BGR),
    )
    triplet = predict_files(
        model, tmp_path / "triplet.png", tmp_path / "sparse.png", tmp_path / "K.npy", None
    )
    assert np.array_equal(triplet, depth)
    with pytest.raises(PredictError, match="missing.png"):
        predict_files(
            model, tmp_path / "missing.png", tmp_path / "sparse.png", tmp_path / "K.npy", None
        )
    (tmp_path / "bad.txt").write_text("1 2 3\n4 5 6\n")
    with pytest.raises(PredictError, match="bad.txt"):
        predict_files(
            model, tmp_path / "image.png", tmp_path / "sparse.png", tmp_path / "bad.txt", None
        )
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint16))
    with pytest.raises(PredictError, match="small.png"):
        predict_files(
            model, tmp_path / "image.png", tmp_path / "small.png", tmp_path / "K.npy", None
        )
    with pytest.raises(PredictError, match="out.jpg"):
        predict_files(
            model,
            tmp_path / "image.png",
            tmp_path / "sparse.png",
            tmp_path / "K.npy",
            tmp_path / "out.jpg",
        )
