"""Experience Replay (paper §3, "Experience Replay").

**Buffer.** After each stage, ``buffer_size`` (64, paper) training samples of that stage's
dataset are chosen uniformly at random without replacement, reproducibly:
``randperm(n, seed=derive_seed(buffer_seed or run seed, "replay-buffer", stage, dataset))``.
A dataset with fewer samples is kept whole. The buffer stores references only (stage, dataset
name, sample indices and keys), never pixels; it persists across stages and in ``state_dict``.
Each replayed sample is re-read through ``ctx.make_batch`` (full frame) and then cropped like the
training stream (``train.crop``: a random x offset, bottom-aligned, as the official crop).

**Composition of a step** (``composition``):

* ``"add"`` (default, as the official code: 4 new + 4 replay): the new batch is kept whole
  (``train.batch_size`` samples) and ``replay_batch_size`` (default: ``train.batch_size``) replay
  samples are added, so the step is 50/50 new and replay;
* ``"split"``: the paper read literally, the step's total stays ``train.batch_size``: the new
  batch is cut to its first ``ceil(B/2)`` samples and the other ``floor(B/2)`` are replay.

The replay part is split evenly across the previous datasets (the remainder goes to the earliest
ones), one extra ``Batch`` per previous dataset (datasets differ in image size). Every previous
dataset gets at least ``min_per_dataset`` (2) samples per step, because a batch-norm layer in
train mode (the pose net's) fails on a batch of one: with batch 4 a fourth stage is 4 + 2 + 2 + 2,
not 4 + 2 + 1 + 1. Each step draws its samples without replacement from the
dataset's buffer (with wrap-around when it asks for more than the buffer holds) from a generator
seeded by ``(run seed, stage, step, dataset position)``, so a resumed run draws the same samples
and no RNG state needs saving.

**Loss.** The harness sums the unsupervised loss of every batch (each a mean over its samples), so
the loss is ``L_new + sum_d L_replay,d``: with one previous dataset exactly the paper's
``L_new + L_replay``; with two, each replayed sample weighs twice a new one, as in the official
code.

Stage 1 has no previous dataset: it trains like Finetuned and fills the first buffer.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Mapping

import torch
from pydantic import Field

from uncle_bench.api import (
    Batch,
    CLStrategy,
    DatasetAdapter,
    StageContext,
    StrategyParams,
    crop_batch,
    derive_seed,
    require,
    slice_batch,
)

STATE_VERSION = 1


class ReplayParams(StrategyParams):
    buffer_size: int = Field(64, ge=1, description="samples kept per previous dataset (paper: 64)")
    replay_batch_size: int | None = Field(
        None, ge=1,
        description="replay samples per step over all previous datasets with composition='add'; "
        "None = train.batch_size (50/50)",
    )
    composition: Literal["add", "split"] = Field(
        "add",
        description="add: new batch whole + replay samples (official 4 + 4); split: half the new "
        "batch replaced by replay samples",
    )
    buffer_seed: int | None = Field(
        None, ge=0, description="seed of the buffer choice; None = the run seed"
    )
    min_per_dataset: int = Field(
        2, ge=1,
        description="fewest replay samples per previous dataset and step (2: a batch-norm layer in "
        "train mode, e.g. the pose net's, fails on a batch of one)",
    )


class Replay(CLStrategy):
    """Experience Replay; the module docstring lists the choices."""

    name = "replay"
    Params = ReplayParams
    #: stage 1 trains as Finetuned (no earlier model or data); its after_stage still runs
    first_changed_stage = 2
    #: its step hooks do nothing in stage 1 (no buffer: transform_batches adds nothing)
    first_observed_stage = 2

    def __init__(self, params=None):
        super().__init__(params)
        #: one entry per finished stage, in stage order: {"stage", "dataset", "indices", "keys", ...}
        self.buffers: list[dict[str, Any]] = []

    # -- buffer --------------------------------------------------------------------------------

    def _buffer_seed(self, ctx: StageContext) -> int:
        return ctx.seed if self.params.buffer_seed is None else self.params.buffer_seed

    def select_buffer(self, ctx: StageContext) -> dict[str, Any]:
        """The buffer entry of ``ctx.dataset`` (called after its stage)."""
        adapter = ctx.dataset
        n = adapter.num_train()
        size = min(self.params.buffer_size, n)
        g = torch.Generator().manual_seed(
            derive_seed(self._buffer_seed(ctx), "replay-buffer", ctx.stage, adapter.name)
        )
        indices = sorted(torch.randperm(n, generator=g)[:size].tolist())
        keys = [adapter.train_sample(i).key for i in indices]
        return {"stage": ctx.stage, "dataset": adapter.name, "indices": indices, "keys": keys}

    def after_stage(self, ctx: StageContext) -> None:
        entry = self.select_buffer(ctx)
        self.buffers = [b for b in self.buffers if b["stage"] < ctx.stage] + [entry]

    def before_stage(self, ctx: StageContext) -> None:
        self._check_buffers(ctx)

    def _check_buffers(self, ctx: StageContext) -> None:
        have = [(b["stage"], b["dataset"]) for b in self.buffers]
        want = [(j, a.name) for j, a in enumerate(ctx.previous, start=1)]
        if have != want:
            raise ValueError(
                f"strategy {self.name!r}: stage {ctx.stage} needs buffers for {want}, "
                f"the state holds {have}"
            )

    # -- steps ---------------------------------------------------------------------------------

    def composition(self, batch_size: int, n_previous: int) -> tuple[int, list[int]]:
        """``(new samples, [replay samples per previous dataset])`` of a step."""
        if n_previous == 0:
            return batch_size, []
        if self.params.composition == "split":
            n_new = max(1, math.ceil(batch_size / 2))
            total = batch_size - n_new
        else:
            n_new = batch_size
            total = self.params.replay_batch_size or batch_size
        base, extra = divmod(total, n_previous)
        low = self.params.min_per_dataset
        return n_new, [max(low, base + (1 if j < extra else 0)) for j in range(n_previous)]

    def replay_batch(
        self, ctx: StageContext, position: int, adapter: DatasetAdapter, count: int
    ) -> Batch:
        entry = self.buffers[position]
        g = torch.Generator().manual_seed(
            derive_seed(ctx.seed, "replay-draw", ctx.stage, ctx.step, position)
        )
        size = len(entry["indices"])
        order: list[int] = []
        while len(order) < count:
            order += torch.randperm(size, generator=g).tolist()
        picks = order[:count]
        batch = ctx.make_batch(adapter, [entry["indices"][p] for p in picks])
        expected = [entry["keys"][p] for p in picks]
        if list(batch.keys) != expected:
            raise ValueError(
                f"strategy {self.name!r}: dataset {adapter.name!r} returned keys {batch.keys[:3]} "
                f"for buffer indices that were {expected[:3]} when the buffer was made; its "
                "content changed since"
            )
        crop = ctx.train_crop(adapter)
        if crop is not None:
            height, width = batch.image.shape[-2:]
            if crop[0] > height or crop[1] > width:
                raise ValueError(
                    f"train crop {crop[0]}x{crop[1]} is larger than the frames of dataset "
                    f"{adapter.name!r} ({height}x{width}); set train.crop"
                )
            xs = torch.randint(0, width - crop[1] + 1, (count,), generator=g).tolist()
            batch = crop_batch(batch, crop, xs, height - crop[0])
        return batch

    def transform_batches(self, batches: list[Batch], ctx: StageContext) -> list[Batch]:
        if not self.buffers or not ctx.previous:
            return batches
        new = batches[0]
        n_new, counts = self.composition(len(new), len(ctx.previous))
        if n_new < len(new):
            new = slice_batch(new, 0, n_new)
        extra = [
            self.replay_batch(ctx, j, adapter, counts[j]) for j, adapter in enumerate(ctx.previous)
        ]
        return [new, *batches[1:], *extra]

    # -- state ---------------------------------------------------------------------------------

    _entry_keys: tuple[str, ...] = ("stage", "dataset", "indices", "keys")

    def state_dict(self) -> dict[str, Any]:
        return {"version": STATE_VERSION, "buffers": [dict(b) for b in self.buffers]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(state, ("version", "buffers"), self.name)
        if state["version"] != STATE_VERSION:
            raise ValueError(f"strategy {self.name!r}: state version {state['version']} is not {STATE_VERSION}")
        buffers = []
        for i, entry in enumerate(state["buffers"]):
            require(entry, self._entry_keys, f"{self.name} (buffers[{i}])")
            if len(entry["indices"]) != len(entry["keys"]):
                raise ValueError(f"strategy {self.name!r}: buffers[{i}] has {len(entry['indices'])} indices but {len(entry['keys'])} keys")
            buffers.append(dict(entry, indices=[int(x) for x in entry["indices"]], keys=list(entry["keys"])))
        self.buffers = buffers
