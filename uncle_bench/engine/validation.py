"""Validation splits held out of each dataset's *training* samples (``eval.validation``).

Hyper-parameters are chosen on data the run never trains on and that is not the evaluation split
(:mod:`uncle_bench.reporting.selection`). With ``eval.validation = v > 0`` every dataset of the
sequence keeps back

* ``v`` training samples when ``v`` is a count (1, 2, ...), or
* ``max(1, round(v * num_train))`` when ``v`` is a fraction in (0, 1),

chosen by index only: the first ``count`` entries of the permutation of ``range(num_train)``
drawn from ``derive_seed(0, "validation-split", name, num_train)`` (sorted). The split depends on
the dataset's name, its training-set size and the count, never on the run's seed, strategy or
params, so every run of a hyper-parameter grid (and every seed) holds out the same samples.

The run then sees each dataset through :class:`HeldOut`, a view whose training samples are the
others, renumbered ``0 .. num_train - count - 1`` (keys unchanged): the batch stream, replay and
CMP buffers, Fisher passes and anything else a strategy or model reads of ``ctx.dataset`` never
reach a held-out sample. After every stage (and stage 0) the runner scores the model on each
dataset's held-out samples with that dataset's evaluation protocol (range, crop; full frames, no
training crop) and stores the rows as split ``'val'`` (``results.split``); the evaluation rows
(split ``'eval'``) are computed as without validation.

Ground truth for a training sample comes from the adapter's ``train_ground_truth(index)`` (the
method ScaffNet's supervised pre-training already uses). The synthetic twins return their dense
rendered depth there, while their evaluation frames carry a simulated sensor's ground truth
(holes, accumulated lidar), so validation and evaluation errors are not on one scale: only the
order of candidates on validation is used. A dataset without ``train_ground_truth`` cannot have a
validation split; asking for one is an error naming it, raised before any run row is written.

``v = 0`` (the default) builds no view: the adapters, the rows and every hash are those of a
configuration without the field.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch

from uncle_bench.core.interfaces import DatasetAdapter
from uncle_bench.core.samples import EvalSample, TrainSample
from uncle_bench.core.seeding import derive_seed

__all__ = ["validation_count", "held_out_indices", "HeldOut", "ValidationSplit",
           "with_validation"]


def validation_count(value: float, num_train: int) -> int:
    """How many of ``num_train`` samples ``eval.validation = value`` holds out: ``0`` for 0, the
    count for ``value >= 1``, ``max(1, round(value * num_train))`` for a fraction in (0, 1)."""
    if value <= 0:
        return 0
    if value < 1:
        return max(1, int(round(value * num_train)))
    return int(value)


def held_out_indices(name: str, num_train: int, count: int) -> list[int]:
    """The held-out training indices of dataset ``name`` (sorted): the first ``count`` of the
    permutation drawn from ``derive_seed(0, "validation-split", name, num_train)``. Growing the
    count keeps the samples held out before (a prefix of one permutation)."""
    g = torch.Generator().manual_seed(derive_seed(0, "validation-split", name, num_train))
    order = torch.randperm(num_train, generator=g).tolist()
    return sorted(order[:count])


class HeldOut(DatasetAdapter):
    """``inner`` without its held-out training samples (a view; nothing is copied).

    Training index ``i`` of the view is ``inner``'s ``kept[i]``; evaluation, protocol, setting,
    crop, name and fingerprint are ``inner``'s (the validation setting enters the stage and
    training keys through the configuration, :mod:`uncle_bench.engine.identity`). Other
    attributes are looked up on ``inner``; the index-taking extras of the synthetic twins
    (``train_pose``, ``train_depth``, ``train_ground_truth``) are renumbered like
    ``train_sample``."""

    def __init__(self, inner: DatasetAdapter, value: float):
        if not callable(getattr(inner, "train_ground_truth", None)):
            raise ValueError(
                f"eval.validation={value:g}: dataset {inner.name!r} provides no ground truth for "
                "its training samples (no train_ground_truth(index) method), so no validation "
                "split can be held out of its training data; set eval.validation=0 or add "
                "train_ground_truth to its adapter"
            )
        self.inner = inner
        self.value = value
        self.name = inner.name  # type: ignore[misc]
        self.setting = inner.setting  # type: ignore[misc]
        self.protocol = inner.protocol  # type: ignore[misc]
        self.train_crop = inner.train_crop  # type: ignore[misc]
        self.Options = inner.Options  # type: ignore[misc]
        self.root, self.options = inner.root, inner.options
        self._kept: list[int] | None = None
        self._held: list[int] | None = None

    def __getattr__(self, attr: str) -> Any:  # only called for what the view does not define
        if attr == "inner":
            raise AttributeError(attr)
        return getattr(self.inner, attr)

    # -- the split ------------------------------------------------------------------------------

    def _split(self) -> tuple[list[int], list[int]]:
        if self._kept is None:
            n = self.inner.num_train()
            count = validation_count(self.value, n)
            if count >= n:
                raise ValueError(
                    f"eval.validation={self.value:g} holds out {count} of dataset "
                    f"{self.name!r}'s {n} training samples; at least one must stay for training"
                )
            held = held_out_indices(self.name, n, count)
            chosen = set(held)
            self._held = held
            self._kept = [i for i in range(n) if i not in chosen]
        assert self._held is not None
        return self._kept, self._held

    @property
    def held_out(self) -> list[int]:
        """``inner``'s training indices held out (sorted)."""
        return list(self._split()[1])

    @property
    def kept(self) -> list[int]:
        """``inner``'s training indices the view trains on, in order."""
        return list(self._split()[0])

    def _inner_index(self, index: int) -> int:
        kept = self._split()[0]
        i = int(index)
        if not 0 <= i < len(kept):
            raise IndexError(f"dataset {self.name!r}: train index {index} out of range "
                             f"[0, {len(kept)}) ({len(self._split()[1])} held out for validation)")
        return kept[i]

    # -- the adapter interface --------------------------------------------------------------------

    def prepare(self) -> None:
        self.inner.prepare()
        self._split()

    def num_train(self) -> int:
        return len(self._split()[0])

    def train_sample(self, index: int) -> TrainSample:
        return self.inner.train_sample(self._inner_index(index))

    def num_eval(self) -> int:
        return self.inner.num_eval()

    def eval_sample(self, index: int) -> EvalSample:
        return self.inner.eval_sample(index)

    def fingerprint(self) -> dict[str, Any]:
        return self.inner.fingerprint()

    def train_ground_truth(self, index: int) -> torch.Tensor:
        return self.inner.train_ground_truth(self._inner_index(index))  # type: ignore[attr-defined]

    def train_pose(self, index: int):
        return self.inner.train_pose(self._inner_index(index))  # type: ignore[attr-defined]

    def train_depth(self, index: int) -> torch.Tensor:
        return self.inner.train_depth(self._inner_index(index))  # type: ignore[attr-defined]

    def inspect_sample(self, split: str, index: int) -> dict[str, Any]:
        return self.inner.inspect_sample(
            split, self._inner_index(index) if split == "train" else index)

    def validation_split(self) -> "ValidationSplit":
        """The held-out samples as evaluation frames (for :func:`uncle_bench.evaluation.errors.evaluate`)."""
        return ValidationSplit(self.inner, self.held_out)


class ValidationSplit:
    """Held-out training samples of ``inner`` as evaluation frames: frame t of triplet ``index``
    with its sparse depth and intrinsics, ``inner.train_ground_truth(index)`` as ground truth and
    ``inner.protocol``; what :func:`~uncle_bench.evaluation.errors.evaluate` reads of an adapter
    (``name``, ``protocol``, ``num_eval``, ``eval_sample``)."""

    def __init__(self, inner: DatasetAdapter, indices: Sequence[int]):
        self.inner = inner
        self.indices = list(indices)
        self.name = inner.name
        self.protocol = inner.protocol

    def num_eval(self) -> int:
        return len(self.indices)

    def eval_sample(self, index: int) -> EvalSample:
        i = self.indices[int(index)]
        sample = self.inner.train_sample(i)
        gt = self.inner.train_ground_truth(i)  # type: ignore[attr-defined]
        want = (1, *sample.image.shape[-2:])
        if tuple(gt.shape) != want:
            raise ValueError(f"dataset {self.name!r}: train_ground_truth({i}) has shape "
                             f"{tuple(gt.shape)}, expected {want} (the frame's)")
        return EvalSample(image=sample.image, sparse_depth=sample.sparse_depth,
                          intrinsics=sample.intrinsics, ground_truth=gt.float(),
                          key=f"val/{sample.key}", dataset=self.name)


def with_validation(adapters: Sequence[DatasetAdapter], value: float) -> list[DatasetAdapter]:
    """``adapters`` as they are for ``value == 0``, else each wrapped in :class:`HeldOut`."""
    if not value:
        return list(adapters)
    return [HeldOut(a, value) for a in adapters]
