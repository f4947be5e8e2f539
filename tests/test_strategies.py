"""The built-in continual-learning strategies: each does what its name says, runs through the
runner, resumes, and round-trips its state."""

from __future__ import annotations

import io
import math
import shutil
import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

import fake_datasets
from helpers import crash_in_stage
from uncle_bench.api import (
    compute_fisher,
    crop_batch,
    named_depth_parameters,
    slice_batch,
)
from uncle_bench.engine.config import TrainConfig, build_config
from uncle_bench.engine.runner import resume_run, run_sequence
from uncle_bench.engine.stream import BatchStream, make_batch
from uncle_bench.engine.training import train_stage
from uncle_bench.interfaces import DepthModel, StageContext
from uncle_bench.ops.losses import LossWeights, unsupervised_loss
from uncle_bench.plugins import PluginSource, load_registry
from uncle_bench.results.store import ResultStore
from uncle_bench_plugins.strategies import ANCL, CMP, EWC, STRATEGIES, LwF, Replay
from uncle_bench_plugins.strategies.cmp import embed_with_model, encoder_module

FIVE = ["ewc", "lwf", "replay", "cmp", "ancl"]
LOSS = LossWeights(w_smoothness=0.1)


# --------------------------------------------------------------------------------------------
# A toy model and a hand-made stage context
# --------------------------------------------------------------------------------------------


class ToyModel(DepthModel):
    """Tiny, vmap-friendly: ``d = 1 + 3 sigmoid(conv(conv(I, z, v)))``, translation-only pose."""

    name = "toy"

    def __init__(self):
        super().__init__("indoor", 0.1, 8.0)
        self.image_encoder = nn.Identity()  # what CMP's default encoder finds
        self.depth_net = nn.Sequential(
            nn.Conv2d(5, 4, 3, padding=1), nn.Tanh(), nn.Conv2d(4, 1, 3, padding=1)
        )
        self.pose_net = nn.Linear(6, 3)

    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        image = self.image_encoder(image)
        x = torch.cat([image, sparse_depth, validity], dim=1)
        return 1.0 + 3.0 * torch.sigmoid(self.depth_net(x))

    def forward_pose(self, image_t, image_tau):
        t = 0.05 * self.pose_net(torch.cat([image_t.mean((2, 3)), image_tau.mean((2, 3))], 1))
        eye = torch.eye(4, dtype=t.dtype, device=t.device).expand(t.shape[0], 4, 4)
        return eye + F.pad(t.unsqueeze(-1), (3, 0, 0, 1))


def loss_fn(model, batch):
    return unsupervised_loss(model, batch, LOSS)


def adapters(n=8, classes=(fake_datasets.FakeA, fake_datasets.FakeB, fake_datasets.FakeC)):
    return [cls(None, {"num_train": n}) for cls in classes]


def make_ctx(model, datasets, stage, *, seed=0, batch_size=4, config=None):
    return StageContext(
        stage=stage,
        model=model,
        dataset=datasets[stage - 1],
        previous=datasets[: stage - 1],
        device=torch.device("cpu"),
        seed=seed,
        batch_size=batch_size,
        loss_fn=loss_fn,
        make_optimizer=lambda params: torch.optim.Adam(params, lr=1e-2),
        make_batch=lambda a, idx: make_batch(a, idx),
        config=config,
    )


class FakeD(fake_datasets.FakeA):
    name = "fake-d"
    depth = 4.0


def toy(seed=0):
    torch.manual_seed(seed)
    return ToyModel()


def run_steps(model, strategy, ctx, steps=3, lr=1e-2):
    """The training loop itself (uncle_bench.training.train_stage) for ``steps`` steps."""
    train = TrainConfig(unit="steps", schedule=[{"lr": lr, "until": steps}], batch_size=ctx.batch_size, log_every=1)
    stream = BatchStream(ctx.dataset, ctx.batch_size, ctx.seed, ctx.stage, None)
    optimizer = torch.optim.Adam(model.depth_parameters() + model.pose_parameters(), lr=lr)
    return train_stage(model, strategy, ctx, stream, optimizer, train)


def perturb(model, scale=0.05, seed=1):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.depth_parameters():
            p.add_(scale * torch.randn(p.shape, generator=g))


def roundtrip(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


# --------------------------------------------------------------------------------------------
# Registration and defaults
# --------------------------------------------------------------------------------------------


def test_all_six_are_registered_as_plugins_with_the_paper_defaults():
    registry = load_registry(strict=True)
    assert {"finetune", *FIVE} <= set(registry.names("strategies"))
    assert [cls.name for cls, _ in STRATEGIES] == ["finetune", "ewc", "lwf", "replay", "cmp", "ancl"]
    assert EWC().params.lambda_ewc == 1.0
    assert LwF().params.lambda_lwf == 0.5
    assert Replay().params.buffer_size == 64
    assert ANCL().params.lambda_ewc == 1.0 and ANCL().params.lambda_aux == 0.5
    assert CMP().params.threshold == 0.9935 and CMP().params.buffer_size == 64
    with pytest.raises(ValueError):
        EWC({"lam": 1})  # unknown keys are rejected


# --------------------------------------------------------------------------------------------
# EWC
# --------------------------------------------------------------------------------------------


def manual_fisher(model, adapter, per_sample=True, batch_size=4):
    """Squared gradients by hand: one autograd.grad per sample (or per batch)."""
    params = named_depth_parameters(model)
    acc = {n: torch.zeros_like(p) for n, p in params.items()}
    model.eval()
    n = adapter.num_train()
    for start in range(0, n, batch_size):
        batch = make_batch(adapter, range(start, min(n, start + batch_size)))
        parts = [slice_batch(batch, i, i + 1) for i in range(len(batch))] if per_sample else [batch]
        for part in parts:
            grads = torch.autograd.grad(loss_fn(model, part)[0], list(params.values()))
            for name, g in zip(params, grads):
                acc[name] += g**2
    model.train()
    return {name: a / n for name, a in acc.items()}


@pytest.mark.parametrize("backend", ["vmap", "loop"])
def test_fisher_equals_squared_per_sample_gradients_by_hand(backend):
    model, data = toy(), adapters(6)
    ctx = make_ctx(model, data, 1)
    fisher, info = compute_fisher(model, data[0], ctx, mode="per_sample", backend=backend)
    assert info == {"samples": 6, "mode": "per_sample", "backend": backend}
    expected = manual_fisher(model, data[0], per_sample=True)
    assert set(fisher) == set(expected) == {"depth_net.0.weight", "depth_net.0.bias", "depth_net.2.weight", "depth_net.2.bias"}
    for name in expected:
        torch.testing.assert_close(fisher[name], expected[name], rtol=1e-4, atol=1e-10)
    assert all(f.abs().sum() > 0 for f in fisher.values())
    assert all(f.grad_fn is None and not f.requires_grad for f in fisher.values())  # no graph kept
    assert model.training  # mode restored


class WithPoses(fake_datasets.FakeA):
    """Samples that carry given relative poses (``train.pose = "dataset"``)."""

    name = "with-poses"

    def train_sample(self, i):
        sample = super().train_sample(i)
        pose = torch.eye(4)
        pose[:3, 3] = torch.tensor([0.01 * (i + 1), 0.0, 0.02])
        sample.pose_prev, sample.pose_next = pose, pose.inverse()
        return sample


def given_pose_loss(model, batch):
    return unsupervised_loss(model, batch, LOSS, pose_source="dataset")


@pytest.mark.parametrize("backend", ["vmap", "loop"])
def test_fisher_with_given_poses(backend):
    model, data = toy(), [WithPoses(None, {"num_train": 4})]
    ctx = make_ctx(model, data, 1)
    ctx.loss_fn = given_pose_loss
    fisher, _ = compute_fisher(model, data[0], ctx, backend=backend)
    params = named_depth_parameters(model)
    expected = {n: torch.zeros_like(p) for n, p in params.items()}
    model.eval()
    for i in range(4):
        grads = torch.autograd.grad(given_pose_loss(model, make_batch(data[0], [i]))[0], list(params.values()))
        for n, g in zip(params, grads):
            expected[n] += g**2 / 4
    for n in expected:
        torch.testing.assert_close(fisher[n], expected[n], rtol=1e-4, atol=1e-10)


def test_slices_and_crops_keep_the_given_poses():
    batch = make_batch(WithPoses(None, {"num_train": 4}), range(4))
    part = slice_batch(batch, 1, 3)
    assert part.keys == batch.keys[1:3] and part.pose_prev.shape == (2, 4, 4)
    torch.testing.assert_close(part.pose_next, batch.pose_next[1:3])
    cropped = crop_batch(batch, (16, 20), [0, 4, 8, 12], 8)
    assert cropped.image.shape == (4, 3, 16, 20) and cropped.validity.shape == (4, 1, 16, 20)
    torch.testing.assert_close(cropped.pose_prev, batch.pose_prev)
    torch.testing.assert_close(cropped.intrinsics[:, 0, 2], batch.intrinsics[:, 0, 2] - torch.tensor([0.0, 4, 8, 12]))


def test_per_batch_fisher_is_the_official_estimate():
    model, data = toy(), adapters(8)
    fisher, info = compute_fisher(model, data[0], make_ctx(model, data, 1), mode="per_batch")
    expected = manual_fisher(model, data[0], per_sample=False)
    for name in expected:
        torch.testing.assert_close(fisher[name], expected[name], rtol=1e-5, atol=1e-12)


def test_fisher_pass_shows_progress_and_can_be_subsampled():
    model, data = toy(), adapters(8)
    calls = []

    def progress(iterable, desc, total):
        calls.append((desc, total))
        return iterable

    ctx = make_ctx(model, data, 1)
    ctx.progress = progress
    _, info = compute_fisher(model, data[0], ctx, max_samples=5, batch_size=2, desc="ewc fisher")
    assert info["samples"] == 5
    assert calls == [("ewc fisher fake-a", 3)]


def test_auto_backend_falls_back_to_the_loop_for_a_model_vmap_cannot_run():
    class NotVmappable(ToyModel):
        def forward_depth(self, image, sparse_depth, validity, intrinsics):
            offset = torch.from_numpy(sparse_depth.detach().cpu().numpy()).mean()  # leaves torch
            return super().forward_depth(image, sparse_depth, validity, intrinsics) + 0 * offset

    torch.manual_seed(0)
    model, data = NotVmappable(), adapters(4)
    with pytest.warns(RuntimeWarning, match="vmap"):
        fisher, info = compute_fisher(model, data[0], make_ctx(model, data, 1))
    assert info["backend"] == "loop"
    expected = manual_fisher(model, data[0])
    for name in expected:
        torch.testing.assert_close(fisher[name], expected[name], rtol=1e-4, atol=1e-10)


def test_ewc_penalty_is_zero_at_theta_star_and_its_gradient_points_back():
    model, data = toy(), adapters(6)
    ewc = EWC({"lambda_ewc": 2.0, "fisher_backend": "vmap"})
    ctx1 = make_ctx(model, data, 1)
    ewc.before_stage(ctx1)
    assert ewc.loss_terms([], [], ctx1) == {}  # stage 1: nothing to protect yet
    ewc.after_stage(ctx1)
    assert ewc.fisher_stages == [1]
    ctx2 = make_ctx(model, data, 2)
    ewc.before_stage(ctx2)
    star = {n: p.detach().clone() for n, p in named_depth_parameters(model).items()}
    penalty = ewc.loss_terms([], [], ctx2)["ewc"]
    assert penalty.item() == 0.0

    perturb(model)
    params = named_depth_parameters(model)
    penalty = ewc.loss_terms([], [], ctx2)["ewc"]
    by_hand = 0.5 * 2.0 * sum((ewc.fisher[n] * (p - star[n]) ** 2).sum() for n, p in params.items())
    torch.testing.assert_close(penalty, by_hand)
    grads = torch.autograd.grad(penalty, list(params.values()))
    for (name, p), g in zip(params.items(), grads):
        torch.testing.assert_close(g, 2.0 * ewc.fisher[name] * (p.detach() - star[name]))
        # -grad points from theta towards theta*: it never increases any coordinate's distance
        assert ((-g) * (star[name] - p.detach()) >= 0).all()
    # a small step along -grad reduces the penalty
    with torch.no_grad():
        for p, g in zip(params.values(), grads):
            p -= 1e-3 * g / max(float(g.abs().max()), 1e-12)
    assert ewc.loss_terms([], [], ctx2)["ewc"] < penalty


def test_ewc_fisher_accumulates_across_stages_with_decay():
    data = adapters(4)
    fishers = {}
    for decay in (1.0, 0.0, 0.5):
        model = toy()
        ewc = EWC({"fisher_decay": decay, "fisher_backend": "vmap"})
        for stage in (1, 2):
            ctx = make_ctx(model, data, stage)
            ewc.before_stage(ctx)
            ewc.after_stage(ctx)
        fishers[decay] = ewc.fisher
    model = toy()
    f1, _ = compute_fisher(model, data[0], make_ctx(model, data, 1), backend="vmap")
    f2, _ = compute_fisher(model, data[1], make_ctx(model, data, 2), backend="vmap")
    for name in f1:
        torch.testing.assert_close(fishers[1.0][name], f1[name] + f2[name])
        torch.testing.assert_close(fishers[0.0][name], f2[name])
        torch.testing.assert_close(fishers[0.5][name], 0.5 * f1[name] + f2[name])


# --------------------------------------------------------------------------------------------
# LwF
# --------------------------------------------------------------------------------------------


def test_lwf_is_zero_when_the_model_equals_the_frozen_copy():
    model, data = toy(), adapters(4)
    lwf = LwF()
    ctx1 = make_ctx(model, data, 1)
    lwf.before_stage(ctx1)
    assert lwf.frozen is None and lwf.loss_terms([], [], ctx1) == {}
    lwf.after_stage(ctx1)

    ctx2 = make_ctx(model, data, 2)
    lwf.before_stage(ctx2)
    batch = make_batch(data[1], [0, 1, 2, 3])
    depth = loss_fn(model, batch)[2]
    assert lwf.loss_terms([batch], [depth], ctx2)["lwf"].item() == 0.0

    perturb(model, 0.2)
    depth = loss_fn(model, batch)[2]
    term = lwf.loss_terms([batch], [depth], ctx2)["lwf"]
    with torch.no_grad():
        teacher = lwf.frozen.forward_depth(batch.image, batch.sparse_depth, batch.validity, batch.intrinsics)
    torch.testing.assert_close(term, 0.5 * ((depth - teacher) ** 2).mean())
    assert term.item() > 0
    term.backward()
    assert all(p.grad is None for p in lwf.frozen.parameters())  # the teacher is frozen
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.depth_parameters())
    lwf.after_stage(ctx2)
    assert lwf.frozen is None


# --------------------------------------------------------------------------------------------
# Replay
# --------------------------------------------------------------------------------------------


def replay_after(strategy, data, stages, seed=0, batch_size=4):
    model = toy()
    for stage in range(1, stages + 1):
        ctx = make_ctx(model, data, stage, seed=seed, batch_size=batch_size)
        strategy.before_stage(ctx)
        strategy.after_stage(ctx)
    return model


def test_replay_buffer_is_reproducible_by_seed_and_stores_references():
    data = adapters(100)
    a, b, c = Replay(), Replay(), Replay()
    replay_after(a, data, 2, seed=0)
    replay_after(b, data, 2, seed=0)
    replay_after(c, data, 2, seed=1)
    assert a.buffers == b.buffers
    assert [e["indices"] for e in a.buffers] != [e["indices"] for e in c.buffers]
    for entry, adapter in zip(a.buffers, data):
        assert entry["dataset"] == adapter.name and len(entry["indices"]) == 64
        assert len(set(entry["indices"])) == 64
        assert entry["keys"] == [f"train/{i}" for i in entry["indices"]]
        assert set(entry) == {"stage", "dataset", "indices", "keys"}  # references, no pixels
    small = Replay()
    replay_after(small, adapters(10), 1)
    assert small.buffers[0]["indices"] == list(range(10))  # a small dataset is kept whole
    fixed = Replay({"buffer_seed": 526})
    replay_after(fixed, data, 1, seed=3)
    again = Replay({"buffer_seed": 526})
    replay_after(again, data, 1, seed=4)
    assert fixed.buffers == again.buffers


@pytest.mark.parametrize(
    "params,batch_size,stage,expected",
    [
        ({}, 4, 2, [4, 4]),  # official 4 new + 4 replay
        ({}, 4, 3, [4, 2, 2]),  # replay half split evenly over two previous datasets
        ({"composition": "split"}, 4, 2, [2, 2]),  # the paper literally: half of the batch
        ({"composition": "split"}, 8, 3, [4, 2, 2]),
        ({"replay_batch_size": 5}, 4, 3, [4, 3, 2]),  # remainder to the earliest dataset
        ({"replay_batch_size": 2}, 4, 3, [4, 2, 2]),  # at least 2 per dataset (batch norm)
        ({"replay_batch_size": 2, "min_per_dataset": 1}, 4, 3, [4, 1, 1]),
        ({}, 4, 4, [4, 2, 2, 2]),
        ({}, 4, 1, [4]),  # no previous dataset: no replay
    ],
)
def test_replay_batches_have_the_stated_composition(params, batch_size, stage, expected):
    data = adapters(32, classes=(fake_datasets.FakeA, fake_datasets.FakeB, fake_datasets.FakeC, FakeD))
    replay = Replay({"buffer_size": 16, **params})
    model = replay_after(replay, data, stage - 1, batch_size=batch_size)
    ctx = make_ctx(model, data, stage, batch_size=batch_size)
    replay.before_stage(ctx)
    new = make_batch(data[stage - 1], range(batch_size))
    batches = replay.transform_batches([new], ctx)
    assert [len(b) for b in batches] == expected
    assert [b.dataset for b in batches] == [a.name for a in [data[stage - 1], *data[: stage - 1]]]
    assert batches[0].keys == new.keys[: expected[0]]
    for b, entry in zip(batches[1:], replay.buffers):
        assert set(b.keys) <= set(entry["keys"]) and len(set(b.keys)) == len(b.keys)
    # the same step draws the same samples; another step other ones
    assert [b.keys for b in replay.transform_batches([new], ctx)] == [b.keys for b in batches]
    if stage > 1:
        ctx.step = 5
        assert [b.keys for b in replay.transform_batches([new], ctx)][1:] != [b.keys for b in batches][1:]


def test_replay_samples_are_cropped_like_the_training_stream():
    data = adapters(16)
    config = build_config(preset="smoke", overrides={"model": "toy", "sequence": "x", "train": {"crop": [16, 20]}})
    replay = Replay({"buffer_size": 8})
    model = replay_after(replay, data, 1)
    ctx = make_ctx(model, data, 2, config=config)
    replay.before_stage(ctx)
    _, extra = replay.transform_batches([make_batch(data[1], range(4))], ctx)
    assert extra.image.shape == (4, 3, 16, 20) and extra.sparse_depth.shape == (4, 1, 16, 20)
    full = make_batch(data[0], [int(k.split("/")[1]) for k in extra.keys])
    shift = full.intrinsics[:, 0, 2] - extra.intrinsics[:, 0, 2]
    for i, x0 in enumerate(shift.round().long().tolist()):
        torch.testing.assert_close(extra.image[i], full.image[i, :, 24 - 16 :, x0 : x0 + 20])
    torch.testing.assert_close(full.intrinsics[:, 1, 2] - extra.intrinsics[:, 1, 2], torch.full((4,), 8.0))


def test_replay_detects_a_changed_dataset_and_a_mismatched_sequence():
    data = adapters(16)
    replay = Replay({"buffer_size": 4})
    model = replay_after(replay, data, 1)
    replay.buffers[0]["keys"] = ["other"] * 4
    ctx = make_ctx(model, data, 2)
    replay.before_stage(ctx)
    with pytest.raises(ValueError, match="content changed"):
        replay.transform_batches([make_batch(data[1], range(4))], ctx)
    with pytest.raises(ValueError, match="needs buffers"):
        replay.before_stage(make_ctx(model, [data[1], data[0], data[2]], 2))


# --------------------------------------------------------------------------------------------
# ANCL
# --------------------------------------------------------------------------------------------


def test_ancl_trains_its_auxiliary_network_and_the_main_loss_has_both_terms():
    model, data = toy(), adapters(8)
    ancl = ANCL({"fisher_backend": "vmap"})
    ctx1 = make_ctx(model, data, 1)
    ancl.before_stage(ctx1)
    assert ancl.aux is None
    run_steps(model, ancl, ctx1, steps=2)
    ancl.after_stage(ctx1)

    ctx2 = make_ctx(model, data, 2)
    ancl.before_stage(ctx2)
    star = {n: p.detach().clone() for n, p in named_depth_parameters(model).items()}
    aux_params = named_depth_parameters(ancl.aux)
    assert all(torch.equal(aux_params[n], star[n]) for n in star)
    batch = make_batch(data[1], range(4))
    depth = loss_fn(model, batch)[2]
    terms = ancl.loss_terms([batch], [depth], ctx2)
    assert set(terms) == {"ancl_ewc", "ancl_aux"}
    assert terms["ancl_ewc"].item() == 0.0 and terms["ancl_aux"].item() == 0.0

    log = run_steps(model, ancl, ctx2, steps=4)
    assert {"ancl_ewc", "ancl_aux"} <= set(log.loss_history[-1][1])
    aux_now = named_depth_parameters(ancl.aux)
    assert any(not torch.equal(aux_now[n], star[n]) for n in star)  # the auxiliary net learned
    main_now = named_depth_parameters(model)
    assert any(not torch.equal(aux_now[n], main_now[n]) for n in star)  # and is not the main net

    terms = ancl.loss_terms([batch], [loss_fn(model, batch)[2]], ctx2)
    params = named_depth_parameters(model)
    ewc_hand = 0.5 * 1.0 * sum((ancl.fisher[n] * (p - star[n]) ** 2).sum() for n, p in params.items())
    aux_hand = 0.5 * 0.5 * sum((ancl.fisher[n] * (p - aux_now[n]) ** 2).sum() for n, p in params.items())
    torch.testing.assert_close(terms["ancl_ewc"], ewc_hand)
    torch.testing.assert_close(terms["ancl_aux"], aux_hand)
    assert terms["ancl_ewc"].item() > 0 and terms["ancl_aux"].item() > 0
    # the main backward does not reach the auxiliary network
    for p in ancl.aux.parameters():
        p.grad = None
    (terms["ancl_ewc"] + terms["ancl_aux"]).backward()
    assert all(p.grad is None for p in ancl.aux.parameters())
    ancl.after_stage(ctx2)
    assert ancl.aux is None and ancl.fisher_stages == [1, 2]


def test_ancl_auxiliary_fisher_option_uses_the_auxiliary_gradients():
    model, data = toy(), adapters(8)
    ancl = ANCL({"aux_fisher": "auxiliary", "fisher_backend": "vmap"})
    ctx1 = make_ctx(model, data, 1)
    ancl.before_stage(ctx1)
    ancl.after_stage(ctx1)
    ctx2 = make_ctx(model, data, 2)
    ancl.before_stage(ctx2)
    run_steps(model, ancl, ctx2, steps=3)
    assert ancl._aux_steps == 3
    fa = ancl.aux_fisher()
    assert set(fa) == set(ancl.fisher) and not torch.equal(fa["depth_net.0.weight"], ancl.fisher["depth_net.0.weight"])
    assert all((f >= 0).all() for f in fa.values())


# --------------------------------------------------------------------------------------------
# CMP
# --------------------------------------------------------------------------------------------


class Colours(fake_datasets.FakeA):
    """Each frame a flat random colour (+ noise): batch embeddings differ in direction."""

    name = "colours"

    def _img(self, i):
        g = torch.Generator().manual_seed(i)
        colour = torch.rand(3, 1, 1, generator=g) ** 2
        return (colour + 0.02 * torch.rand(3, fake_datasets.H, fake_datasets.W, generator=g)).clamp(0, 1)


def test_cmp_keeps_batches_dissimilar_to_what_was_stored_when_they_were_added():
    data = [Colours(None, {"num_train": 40})] + adapters(8)[1:]
    delta = 0.97
    cmp = CMP({"threshold": delta, "buffer_size": 12, "selection_batch_size": 2, "top_up": False})
    model = replay_after(cmp, data, 1, batch_size=2)
    entry = cmp.buffers[0]
    selection = entry["selection"]
    assert selection[0]["reason"] == "first"
    kept = [r for r in selection if r["reason"] == "dissimilar"]
    assert kept, "the colours dataset must produce dissimilar batches"
    module = encoder_module(model)
    assert module is model.image_encoder

    def emb(indices):
        return embed_with_model(model, module, make_batch(data[0], indices)).mean(0)

    for position, record in enumerate(selection[1:], start=1):
        j = record["compared_with"]
        assert j < position  # compared with a batch stored before it
        sim = float(F.cosine_similarity(emb(record["indices"]), emb(selection[j]["indices"]), dim=0))
        assert sim < delta
        assert math.isclose(sim, record["similarity"], rel_tol=1e-5)
    assert entry["indices"] == [i for r in selection for i in r["indices"]]
    assert len(entry["indices"]) <= 12 and len(set(entry["indices"])) == len(entry["indices"])
    assert entry["keys"] == [f"train/{i}" for i in entry["indices"]]
    # the same seed gives the same buffer
    again = CMP({"threshold": delta, "buffer_size": 12, "selection_batch_size": 2, "top_up": False})
    replay_after(again, data, 1, batch_size=2)
    assert again.buffers[0]["indices"] == entry["indices"]


def test_cmp_tops_a_short_buffer_up_with_the_least_similar_batches():
    data = adapters(16)
    cmp = CMP({"threshold": -1.0, "buffer_size": 8})  # nothing is ever "dissimilar" enough
    replay_after(cmp, data, 1)
    selection = cmp.buffers[0]["selection"]
    assert [r["reason"] for r in selection] == ["first", "top_up"]
    assert len(cmp.buffers[0]["indices"]) == 8
    strict = CMP({"threshold": -1.0, "buffer_size": 8, "top_up": False})
    replay_after(strict, data, 1)
    assert len(strict.buffers[0]["indices"]) == 4  # only the first batch


def test_cmp_resnet50_option_needs_local_weights(tmp_path):
    with pytest.raises(ValueError, match="resnet50_weights"):
        CMP({"encoder": "resnet50"})
    with pytest.raises(FileNotFoundError, match="not found"):
        CMP({"encoder": "resnet50", "resnet50_weights": str(tmp_path / "missing.pth")})
    from uncle_bench_plugins.strategies.resnet import ResNet50

    torch.manual_seed(0)
    net = ResNet50()
    keys = set(net.state_dict())
    assert {"conv1.weight", "layer1.0.downsample.0.weight", "layer4.2.bn3.running_var", "fc.bias"} <= keys
    assert sum(p.numel() for p in net.parameters()) == 25_557_032  # torchvision's resnet50
    torch.save(net.state_dict(), tmp_path / "r50.pth")
    cmp = CMP({"encoder": "resnet50", "resnet50_weights": str(tmp_path / "r50.pth"), "buffer_size": 4})
    data = adapters(8)
    model = toy()
    emb = cmp.embed(make_ctx(model, data, 1), make_batch(data[0], range(2)))
    assert emb.shape == (2, 2048)
    replay_after(cmp, data, 1)
    assert len(cmp.buffers[0]["indices"]) == 4


# --------------------------------------------------------------------------------------------
# State round trips
# --------------------------------------------------------------------------------------------


STRATEGY_CLASSES = {"ewc": EWC, "lwf": LwF, "replay": Replay, "cmp": CMP, "ancl": ANCL}
PARAMS = {"ewc": {"fisher_backend": "vmap"}, "ancl": {"fisher_backend": "vmap"}, "replay": {"buffer_size": 6}, "cmp": {"buffer_size": 6}}


def step_outputs(strategy, model, ctx):
    """What a strategy contributes to one step: its batches' keys and its loss terms."""
    batch = make_batch(ctx.dataset, range(4))
    batches = strategy.transform_batches([batch], ctx)
    depths = [loss_fn(model, b)[2] for b in batches]
    terms = strategy.loss_terms(batches, depths, ctx)
    return [b.keys for b in batches], {k: v.item() for k, v in terms.items()}


@pytest.mark.parametrize("name", FIVE)
def test_state_round_trips_between_and_within_stages(name):
    cls = STRATEGY_CLASSES[name]
    data = adapters(12)
    model = toy()
    strategy = cls(PARAMS.get(name))
    ctx1 = make_ctx(model, data, 1)
    strategy.before_stage(ctx1)
    run_steps(model, strategy, ctx1, steps=2)
    strategy.after_stage(ctx1)

    # between stages: a fresh instance loaded from the saved state behaves identically
    state = roundtrip(strategy.state_dict())
    fresh = cls(PARAMS.get(name))
    fresh.load_state_dict(state)
    model_b = toy()
    model_b.load_state_dict(model.state_dict())
    ctx2, ctx2b = make_ctx(model, data, 2), make_ctx(model_b, data, 2)
    strategy.before_stage(ctx2)
    fresh.before_stage(ctx2b)
    run_steps(model, strategy, ctx2, steps=2)
    run_steps(model_b, fresh, ctx2b, steps=2)
    for p, q in zip(model.parameters(), model_b.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert step_outputs(strategy, model, ctx2) == step_outputs(fresh, model_b, ctx2b)
    if name in ("ewc", "lwf", "ancl"):
        assert step_outputs(strategy, model, ctx2)[1], "stage 2 must have a loss term"

    # within a stage: the state carries the anchor / frozen / auxiliary weights
    mid = roundtrip(strategy.state_dict())
    fresh2 = cls(PARAMS.get(name))
    fresh2.load_state_dict(mid)
    model_c = toy()
    model_c.load_state_dict(model.state_dict())
    ctx2c = make_ctx(model_c, data, 2)
    ctx2c.step = ctx2.step
    assert step_outputs(fresh2, model_c, ctx2c) == step_outputs(strategy, model, ctx2)
    strategy.after_step(ctx2)
    fresh2.after_step(ctx2c)
    assert step_outputs(fresh2, model_c, ctx2c) == step_outputs(strategy, model, ctx2)
    strategy.after_stage(ctx2)
    fresh2.after_stage(ctx2c)
    assert roundtrip(strategy.state_dict()).keys() == roundtrip(fresh2.state_dict()).keys()


@pytest.mark.parametrize("name", FIVE)
def test_load_state_dict_names_the_missing_key(name):
    cls = STRATEGY_CLASSES[name]
    state = cls(PARAMS.get(name)).state_dict()
    for key in state:
        broken = {k: v for k, v in state.items() if k != key}
        with pytest.raises(ValueError, match=f"no {key!r} key"):
            cls().load_state_dict(broken)
    with pytest.raises(ValueError, match="state has no"):
        cls().load_state_dict({"something": 1})


def test_a_loaded_fisher_must_match_the_model():
    model, data = toy(), adapters(4)
    ewc = EWC({"fisher_backend": "vmap"})
    ctx = make_ctx(model, data, 1)
    ewc.before_stage(ctx)
    ewc.after_stage(ctx)
    state = ewc.state_dict()
    state["fisher"]["depth_net.0.weight"] = torch.zeros(1)
    fresh = EWC()
    fresh.load_state_dict(state)
    with pytest.raises(ValueError, match=r"fisher\['depth_net.0.weight'\] has shape"):
        fresh.before_stage(make_ctx(model, data, 2))


# --------------------------------------------------------------------------------------------
# Through the runner
# --------------------------------------------------------------------------------------------


def _registry():
    registry = load_registry()
    if "synthetic-nyu_v2-scannet-void" in registry.names("sequences") and {
        "synthetic-nyu_v2", "synthetic-scannet", "synthetic-void"
    } <= set(registry.names("datasets")):
        return registry, "synthetic-nyu_v2-scannet-void"
    registry = load_registry(extra_plugins=[(fake_datasets, PluginSource("fake-datasets", "0.0", "fake"))])
    return registry, "fake-abc"


def smoke_config(name, sequence, model="scaffold-unet", height=24, backend="loop", **extra):
    """The smoke preset at a tiny frame size (the synthetic twins take a ``height`` option; the
    in-test fallback datasets ignore it) without the untrained evaluation."""
    fisher = {"fisher_backend": backend, "fisher_samples": 4}
    params = {"ewc": fisher, "ancl": fisher}.get(name, {})
    return build_config(
        preset="smoke",
        overrides={
            "model": model,
            "sequence": sequence,
            "strategy": {"name": name, "params": params},
            "eval": {"untrained": False},
            "data": {"common_options": {"height": height, "num_train": 8, "num_eval": 2}},
            "train": {"schedule": [{"lr": 1e-3, "until": 3}]},
            **extra,
        },
    )


@pytest.mark.slow
@pytest.mark.parametrize("name", FIVE)
def test_strategy_runs_through_the_runner_and_resumes(tmp_path, monkeypatch, name):
    registry, sequence = _registry()
    config = smoke_config(name, sequence)
    reference = run_sequence(config, db_url=str(tmp_path / "ref.sqlite"), workdir=tmp_path / "w", registry=registry)
    for metric, matrix in reference.matrices.items():
        assert not np.isnan(matrix[1:]).any(), metric
    ckpt = torch.load(tmp_path / "w" / "runs" / reference.run_id / "stage-3.pt", weights_only=True)
    state = ckpt["strategy"]
    if name in ("ewc", "ancl"):
        assert state["fisher_stages"] == [1, 2, 3] and state["in_stage"] is None
    if name in ("replay", "cmp"):
        assert [b["dataset"] for b in state["buffers"]] == reference.datasets

    db = str(tmp_path / "r.sqlite")
    with crash_in_stage(monkeypatch, 3), pytest.raises(RuntimeError, match="simulated crash"):
        run_sequence(config, db_url=db, workdir=tmp_path / "w", registry=registry)
    run_id = ResultStore(db).runs()[0]["id"]
    resumed = resume_run(run_id, db_url=db, workdir=tmp_path / "w", registry=registry)
    for metric in reference.matrices:
        np.testing.assert_array_equal(resumed.matrices[metric], reference.matrices[metric])


def test_strategies_differ_from_finetune_through_the_runner(tmp_path):
    registry, sequence = _registry()
    base = run_sequence(smoke_config("finetune", sequence), db_url=str(tmp_path / "f.sqlite"), workdir=tmp_path / "w", registry=registry)
    replay = run_sequence(smoke_config("replay", sequence), db_url=str(tmp_path / "r.sqlite"), workdir=tmp_path / "w", registry=registry)
    np.testing.assert_array_equal(base.matrices["mae"][1], replay.matrices["mae"][1])  # stage 1 alike
    assert not np.array_equal(base.matrices["mae"][2:], replay.matrices["mae"][2:])


PAPER_MODELS = ["voiced", "fusionnet", "kbnet"]


@pytest.mark.slow
@pytest.mark.parametrize("model", PAPER_MODELS)
@pytest.mark.parametrize("name", FIVE)
def test_paper_models_with_each_strategy_run_and_resume(tmp_path, monkeypatch, model, name):
    registry, sequence = _registry()
    if model not in registry.names("models"):
        pytest.skip(f"model {model!r} is not registered yet")
    config = smoke_config(
        name, sequence, model=model, height=32, backend="auto",
        train={"schedule": [{"lr": 1e-4, "until": 2}], "batch_size": 2},
    )
    db = str(tmp_path / "r.sqlite")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # untrained ScaffNet prior, vmap fallback
        reference = run_sequence(config, db_url=str(tmp_path / "ref.sqlite"), workdir=tmp_path / "ref", registry=registry)
        shutil.rmtree(tmp_path / "ref")  # its stage checkpoints (up to 3 x 170 MB) are not needed
        with crash_in_stage(monkeypatch, 3), pytest.raises(RuntimeError, match="simulated crash"):
            run_sequence(config, db_url=db, workdir=tmp_path / "w", registry=registry)
        resumed = resume_run(ResultStore(db).runs()[0]["id"], db_url=db, workdir=tmp_path / "w", registry=registry)
    for metric, matrix in reference.matrices.items():
        assert not np.isnan(matrix[1:]).any(), metric
        np.testing.assert_array_equal(resumed.matrices[metric], matrix)


def test_params_describe_names_types_defaults_and_descriptions():
    from typing import Literal

    from pydantic import Field

    from uncle_bench.interfaces import StrategyParams

    class Toy(StrategyParams):
        weight: float = Field(0.5, description="how much")
        mode: Literal["a", "b"] = "a"
        cap: int | None = None
        needed: int

    rows = {r["name"]: r for r in Toy.describe()}
    assert list(rows) == ["weight", "mode", "cap", "needed"]
    assert rows["weight"] == {"name": "weight", "type": "float", "default": 0.5, "required": False, "description": "how much"}
    assert rows["mode"]["type"] == "'a' | 'b'" and rows["cap"]["type"] == "int | None"
    assert rows["needed"]["required"] and rows["needed"]["default"] is None
