"""Helpers shared by several test modules."""

from __future__ import annotations

import contextlib

import torch

from uncle_bench.engine import runner as runner_module


@contextlib.contextmanager
def crash_in_stage(monkeypatch, stage: int):
    """Inside the block, the runner's ``train_stage`` raises ``RuntimeError("simulated crash")``
    when it reaches ``stage``; the real one is back after the block."""
    real_train = runner_module.train_stage

    def crashing(model, strategy, ctx, *args, **kwargs):
        if ctx.stage == stage:
            raise RuntimeError("simulated crash")
        return real_train(model, strategy, ctx, *args, **kwargs)

    monkeypatch.setattr(runner_module, "train_stage", crashing)
    try:
        yield
    finally:
        monkeypatch.setattr(runner_module, "train_stage", real_train)


def assert_same_outputs(a, b, image, sparse, validity, intrinsics) -> None:
    """Models ``a`` and ``b`` give bit-identical depth and pose on the given inputs."""
    with torch.no_grad():
        assert torch.equal(
            a.forward_depth(image, sparse, validity, intrinsics),
            b.forward_depth(image, sparse, validity, intrinsics),
        )
        assert torch.equal(a.forward_pose(image, image.flip(0)), b.forward_pose(image, image.flip(0)))
