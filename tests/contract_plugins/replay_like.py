"""A minimal experience replay, written as a third-party plugin would be: it imports nothing from
uncle-bench but :mod:`uncle_bench.api`.

After each stage it keeps ``buffer_size`` sample *indices* of that stage's dataset (chosen with a
seeded generator, so the choice is reproducible); during a later stage each step gets one extra
batch of ``per_dataset`` buffered samples per previous dataset, re-read with ``ctx.make_batch``
and cropped like the training stream (``ctx.train_crop`` + ``crop_batch``). The draws are seeded
by ``(seed, stage, step, dataset)``, so the buffer is the only state a resume needs.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from pydantic import Field

from uncle_bench.api import (
    Batch,
    CLStrategy,
    StageContext,
    StrategyParams,
    crop_batch,
    hookimpl,
    require,
    seeded_generator,
)


class ReplayLikeParams(StrategyParams):
    buffer_size: int = Field(4, ge=1, description="sample indices kept per finished dataset")
    per_dataset: int = Field(2, ge=1, description="replayed samples per previous dataset and step")


class ReplayLike(CLStrategy):
    """Experience replay over a buffer of sample indices (see the module docstring)."""

    name = "replay-like"
    Params = ReplayLikeParams

    def __init__(self, params=None):
        super().__init__(params)
        #: one entry per finished stage: {"stage", "dataset", "indices"}
        self.buffers: list[dict[str, Any]] = []

    def after_stage(self, ctx: StageContext) -> None:
        n = ctx.dataset.num_train()
        g = seeded_generator(ctx.seed, "replay-like-buffer", ctx.stage, ctx.dataset.name)
        indices = sorted(torch.randperm(n, generator=g)[: self.params.buffer_size].tolist())
        entry = {"stage": ctx.stage, "dataset": ctx.dataset.name, "indices": indices}
        self.buffers = [b for b in self.buffers if b["stage"] < ctx.stage] + [entry]

    def before_stage(self, ctx: StageContext) -> None:
        have = [b["dataset"] for b in self.buffers]
        want = [adapter.name for adapter in ctx.previous]
        if have != want:
            raise ValueError(f"{self.name}: stage {ctx.stage} needs buffers of {want}, has {have}")

    def _replay_batch(self, ctx: StageContext, position: int) -> Batch:
        adapter, indices = ctx.previous[position], self.buffers[position]["indices"]
        g = seeded_generator(ctx.seed, "replay-like-draw", ctx.stage, ctx.step, position)
        picks = torch.randint(len(indices), (self.params.per_dataset,), generator=g).tolist()
        batch = ctx.make_batch(adapter, [indices[p] for p in picks])
        crop = ctx.train_crop(adapter)
        if crop is None:
            return batch
        height, width = batch.image.shape[-2:]
        xs = torch.randint(0, width - crop[1] + 1, (len(picks),), generator=g).tolist()
        return crop_batch(batch, crop, xs, height - crop[0])  # bottom-aligned, as the stream

    def transform_batches(self, batches: list[Batch], ctx: StageContext) -> list[Batch]:
        return [*batches, *(self._replay_batch(ctx, j) for j in range(len(ctx.previous)))]

    def state_dict(self) -> dict[str, Any]:
        return {"buffers": [dict(b, indices=list(b["indices"])) for b in self.buffers]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(state, ("buffers",), self.name)
        self.buffers = [
            {"stage": int(b["stage"]), "dataset": str(b["dataset"]),
             "indices": [int(i) for i in b["indices"]]}
            for b in state["buffers"]
        ]


@hookimpl
def uncle_bench_register_strategies(register):
    register(ReplayLike.name, ReplayLike, "a minimal experience replay (contract-suite example)")
