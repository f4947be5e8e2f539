"""Training batches: seeded shuffling, the official random crop, and collation.

Randomness (order and crop offsets) is drawn in the main process from a generator seeded by
``(seed, stage, epoch)``, so a run is reproducible with or without loader workers.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Iterator, Sequence

import torch
from torch.utils.data import DataLoader, Dataset

from uncle_bench.core.interfaces import DatasetAdapter, resolve_crop  # noqa: F401 - re-exported
from uncle_bench.core.samples import Batch, TrainSample, collate
from uncle_bench.core.seeding import derive_seed


def crop_sample(sample: TrainSample, crop: tuple[int, int] | None, x0: int, y0: int) -> TrainSample:
    """Crop a triplet to ``crop=(h, w)`` at ``(x0, y0)``; shift the principal point accordingly
    (the image validity map, when the sample has one, is cropped with the frames)."""
    if crop is None:
        return sample
    h, w = crop
    sl = (slice(None), slice(y0, y0 + h), slice(x0, x0 + w))
    K = sample.intrinsics.clone()
    K[0, 2] -= x0
    K[1, 2] -= y0
    validity = sample.image_validity
    return replace(
        sample,
        image=sample.image[sl],
        prev=sample.prev[sl],
        next=sample.next[sl],
        sparse_depth=sample.sparse_depth[sl],
        intrinsics=K,
        image_validity=None if validity is None else validity[sl],
    )


class _CroppedSplit(Dataset):
    def __init__(self, adapter: DatasetAdapter, crop: tuple[int, int] | None):
        self.adapter = adapter
        self.crop = crop

    def __len__(self) -> int:
        return self.adapter.num_train()

    def __getitem__(self, item: tuple[int, int, int]) -> TrainSample:
        index, x0, y0 = item
        return crop_sample(self.adapter.train_sample(index), self.crop, x0, y0)


def _check_crop(adapter: DatasetAdapter, crop: tuple[int, int] | None) -> tuple[int, int]:
    sample = adapter.train_sample(0)
    height, width = sample.image.shape[-2:]
    if crop is not None and (crop[0] > height or crop[1] > width):
        raise ValueError(
            f"train crop {crop[0]}x{crop[1]} is larger than the frames of dataset "
            f"{adapter.name!r} ({height}x{width}); set train.crop"
        )
    return height, width


class BatchStream:
    """Endless stream of batches over one adapter, epoch by epoch.

    Order: a random permutation per epoch (``drop_last``). Crop (the official CL scripts'
    ``horizontal bottom``): x uniform over the valid range, y bottom-aligned.
    """

    def __init__(
        self,
        adapter: DatasetAdapter,
        batch_size: int,
        seed: int,
        stage: int,
        crop: tuple[int, int] | None,
        num_workers: int = 0,
    ):
        n = adapter.num_train()
        if n < batch_size:
            raise ValueError(
                f"dataset {adapter.name!r} has {n} training samples, fewer than the batch size "
                f"{batch_size}"
            )
        self.adapter = adapter
        self.batch_size = batch_size
        self.seed = seed
        self.stage = stage
        self.crop = crop
        self.height, self.width = _check_crop(adapter, crop)
        self.steps_per_epoch = n // batch_size
        self.num_workers = num_workers
        self.epoch = 0
        #: batches yielded since the start of the stage (the stream's position)
        self.position = 0

    def _epoch_plan(self, epoch: int) -> list[list[tuple[int, int, int]]]:
        g = torch.Generator().manual_seed(derive_seed(self.seed, "batches", self.stage, epoch))
        order = torch.randperm(self.adapter.num_train(), generator=g).tolist()
        if self.crop is not None:
            xs = torch.randint(0, self.width - self.crop[1] + 1, (len(order),), generator=g).tolist()
            y0 = self.height - self.crop[0]
        else:
            xs, y0 = [0] * len(order), 0
        items = [(i, x, y0) for i, x in zip(order, xs)]
        return [
            items[b * self.batch_size : (b + 1) * self.batch_size]
            for b in range(self.steps_per_epoch)
        ]

    def state_dict(self) -> dict[str, int]:
        """The stream's position: ``{"stage", "position"}`` (batches yielded this stage), with
        what the batches follow from (``seed``, ``batch_size``, ``num_train``): the batches are a
        function of those, so the position is all a resume needs."""
        return {"stage": self.stage, "position": self.position, "seed": self.seed,
                "batch_size": self.batch_size, "num_train": self.adapter.num_train()}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Continue after ``state["position"]`` batches of the same stage. A state of another
        stage, seed, batch size or training-set size is refused (its batches are not this
        stream's)."""
        mine = {"stage": self.stage, "seed": self.seed, "batch_size": self.batch_size,
                "num_train": self.adapter.num_train()}
        for name, value in mine.items():
            if name in state and int(state[name]) != value:
                raise ValueError(
                    f"batch stream state is for {name} {state[name]}, this stream of dataset "
                    f"{self.adapter.name!r} (stage {self.stage}) has {name} {value}"
                )
        self.position = int(state["position"])
        self.epoch = self.position // self.steps_per_epoch

    def items_at(self, position: int) -> list[int]:
        """The sample indices of the stream's batch number ``position`` (0-based) of the stage."""
        epoch, index = divmod(position, self.steps_per_epoch)
        return [i for i, _x, _y in self._epoch_plan(epoch)[index]]

    def __iter__(self) -> Iterator[Batch]:
        split = _CroppedSplit(self.adapter, self.crop)
        while True:
            plan = self._epoch_plan(self.epoch)[self.position - self.epoch * self.steps_per_epoch :]
            if self.num_workers > 0:
                loader = DataLoader(
                    split, batch_sampler=plan, collate_fn=collate, num_workers=self.num_workers
                )
                batches = iter(loader)
            else:
                batches = (collate([split[item] for item in group]) for group in plan)
            for batch in batches:
                self.position += 1
                yield batch
            self.epoch += 1


def make_batch(adapter: DatasetAdapter, indices: Sequence[int]) -> Batch:
    """A batch of full-frame training samples by index (for replay and Fisher passes)."""
    return collate([adapter.train_sample(int(i)) for i in indices])
