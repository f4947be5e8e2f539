"""Helpers shared by the built-in continual-learning strategies.

* :func:`named_depth_parameters`: the parameters a regulariser acts on (``model.depth_parameters()``),
  keyed by their ``named_parameters()`` name so that stored tensors survive a resume.
* :func:`compute_fisher`: the diagonal empirical Fisher of the unsupervised loss over a dataset
  (per-sample or per-batch squared gradients), batched and with a progress display.
* :func:`ewc_penalty`: ``1/2 sum_i F_i (theta_i - anchor_i)^2``.
* :func:`slice_batch`, :func:`crop_batch`: sub-batches and training crops of a :class:`Batch`.
* :func:`require`: state validation with an error that names the missing key.
* :func:`scheduled_lr`: the run's learning rate at a step (for ANCL's auxiliary optimizer).
"""

from __future__ import annotations

import warnings
from dataclasses import fields, replace
from typing import Any, Iterable, Literal, Mapping, Sequence

import torch
from torch import nn

from uncle_bench.interfaces import Batch, DatasetAdapter, DepthModel, StageContext
from uncle_bench.seeding import derive_seed

FisherMode = Literal["per_sample", "per_batch"]
FisherBackend = Literal["auto", "vmap", "loop"]

_FRAMES = ("image", "prev", "next", "sparse_depth", "validity")  # (N, C, H, W): cropped


def batch_tensors(batch: Batch) -> dict[str, torch.Tensor]:
    """Every per-sample tensor field of ``batch`` that is set (frames, intrinsics, given poses)."""
    out = {}
    for f in fields(batch):
        value = getattr(batch, f.name)
        if isinstance(value, torch.Tensor):
            out[f.name] = value
    return out


# --------------------------------------------------------------------------------------------
# Parameters and state
# --------------------------------------------------------------------------------------------


def named_depth_parameters(model: DepthModel) -> dict[str, nn.Parameter]:
    """``model.depth_parameters()`` keyed by their names in ``model.named_parameters()``."""
    wanted = {id(p) for p in model.depth_parameters()}
    named = {name: p for name, p in model.named_parameters() if id(p) in wanted}
    if len(named) != len(wanted):
        raise ValueError(
            f"model {type(model).__name__}: depth_parameters() returns parameters that are not "
            "in named_parameters()"
        )
    return named


def snapshot(params: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached copies of ``params`` (same device)."""
    return {name: p.detach().clone() for name, p in params.items()}


def to_cpu(tensors: Mapping[str, torch.Tensor] | None) -> dict[str, torch.Tensor] | None:
    if tensors is None:
        return None
    return {name: t.detach().cpu().clone() for name, t in tensors.items()}


def to_device(tensors: Mapping[str, torch.Tensor] | None, device) -> dict[str, torch.Tensor] | None:
    if tensors is None:
        return None
    return {name: t.to(device) for name, t in tensors.items()}


def require(state: Mapping[str, Any], keys: Iterable[str], strategy: str) -> None:
    """Raise ``ValueError`` naming the first key of ``keys`` missing from ``state``."""
    if not isinstance(state, Mapping):
        raise ValueError(f"strategy {strategy!r}: state must be a mapping, got {type(state).__name__}")
    for key in keys:
        if key not in state:
            raise ValueError(
                f"strategy {strategy!r}: state has no {key!r} key (got {sorted(state)}); "
                f"was it written by another strategy?"
            )


def check_tensors_match(
    stored: Mapping[str, torch.Tensor], params: Mapping[str, torch.Tensor], what: str, strategy: str
) -> None:
    """Stored per-parameter tensors must have exactly the parameters' names and shapes."""
    missing = sorted(set(params) - set(stored))
    extra = sorted(set(stored) - set(params))
    if missing or extra:
        raise ValueError(
            f"strategy {strategy!r}: stored {what} does not match the model's depth parameters "
            f"(missing {missing[:3]}{'...' if len(missing) > 3 else ''}, "
            f"unexpected {extra[:3]}{'...' if len(extra) > 3 else ''})"
        )
    for name, p in params.items():
        if tuple(stored[name].shape) != tuple(p.shape):
            raise ValueError(
                f"strategy {strategy!r}: stored {what}[{name!r}] has shape "
                f"{tuple(stored[name].shape)}, the parameter has {tuple(p.shape)}"
            )


# --------------------------------------------------------------------------------------------
# Batches
# --------------------------------------------------------------------------------------------


def slice_batch(batch: Batch, start: int, stop: int) -> Batch:
    """Samples ``start:stop`` of ``batch`` (every tensor field, e.g. given poses, too)."""
    parts = {name: t[start:stop] for name, t in batch_tensors(batch).items()}
    return replace(batch, keys=list(batch.keys[start:stop]), **parts)


def crop_batch(batch: Batch, crop: tuple[int, int], xs: Sequence[int], y0: int) -> Batch:
    """Crop every sample ``i`` of ``batch`` to ``crop=(h, w)`` at ``(xs[i], y0)``; shift the
    principal points (the per-sample equivalent of :func:`uncle_bench.data.crop_sample`)."""
    h, w = crop

    def cut(t: torch.Tensor) -> torch.Tensor:
        return torch.stack([t[i, :, y0 : y0 + h, x : x + w] for i, x in enumerate(xs)])

    K = batch.intrinsics.clone()
    K[:, 0, 2] -= torch.tensor(list(xs), dtype=K.dtype, device=K.device)
    K[:, 1, 2] -= y0
    parts = {name: cut(getattr(batch, name)) for name in _FRAMES}
    return replace(batch, intrinsics=K, **parts)  # relative poses do not change with a crop


def training_crop(ctx: StageContext, adapter: DatasetAdapter) -> tuple[int, int] | None:
    """The crop the run's training stream uses for ``adapter`` (``train.crop``), or ``None``."""
    train = getattr(ctx.config, "train", None)
    if train is None:
        return None
    from uncle_bench.data import resolve_crop

    return resolve_crop(adapter, train.crop)


# --------------------------------------------------------------------------------------------
# Progress and schedule
# --------------------------------------------------------------------------------------------


def with_progress(ctx: StageContext, iterable, desc: str, total: int):
    if ctx.progress is None:
        return iterable
    return ctx.progress(iterable, desc=desc, total=total)


def scheduled_lr(ctx: StageContext, step: int) -> float | None:
    """The run's learning rate at 0-based optimizer step ``step`` of this stage (``None`` when
    the context carries no training configuration)."""
    train = getattr(ctx.config, "train", None)
    if train is None:
        return None
    if train.unit == "steps":
        return train.lr_at(step)
    steps_per_epoch = max(1, ctx.dataset.num_train() // ctx.batch_size)
    return train.lr_at(step // steps_per_epoch)


# --------------------------------------------------------------------------------------------
# EWC
# --------------------------------------------------------------------------------------------


def ewc_penalty(
    params: Mapping[str, torch.Tensor],
    anchor: Mapping[str, torch.Tensor],
    fisher: Mapping[str, torch.Tensor],
) -> torch.Tensor:
    """``1/2 * sum_i F_i (theta_i - anchor_i)^2`` over ``params`` (a scalar; one fused term per
    parameter tensor)."""
    terms = [(fisher[name] * (p - anchor[name]).pow(2)).sum() for name, p in params.items()]
    return 0.5 * torch.stack(terms).sum()


class _LossOfSample(nn.Module):
    """``loss_fn(model, one-sample batch)`` as a module, for :func:`torch.func.functional_call`."""

    def __init__(self, model: DepthModel, loss_fn):
        super().__init__()
        self.model = model
        self._loss_fn = loss_fn
        self.names: tuple[str, ...] = ()  # the Batch fields of the positional inputs
        self.dataset = ""

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        parts = {name: t.unsqueeze(0) for name, t in zip(self.names, tensors)}
        return self._loss_fn(self.model, Batch(dataset=self.dataset, **parts))[0]


def _grads(loss: torch.Tensor, params: list[torch.Tensor]) -> list[torch.Tensor]:
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    return [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params)]


def _per_sample_vmap(wrapper: _LossOfSample, params: dict[str, torch.Tensor], batch: Batch,
                     chunk_size: int | None) -> list[torch.Tensor]:
    """Sum over the samples of ``batch`` of the squared per-sample gradients (torch.func)."""
    from torch.func import functional_call, grad, vmap

    # every other parameter goes in detached too, so no graph of the outer autograd level is built
    others = {
        f"model.{n}": t.detach() for n, t in wrapper.model.named_parameters() if n not in params
    }

    def loss(p, *sample):
        return functional_call(wrapper, {**others, **{f"model.{n}": t for n, t in p.items()}}, sample)

    detached = {n: t.detach() for n, t in params.items()}
    tensors = batch_tensors(batch)
    wrapper.names, wrapper.dataset = tuple(tensors), batch.dataset
    inputs = tuple(tensors.values())
    per_sample = vmap(grad(loss), in_dims=(None,) + (0,) * len(inputs), chunk_size=chunk_size)(
        detached, *inputs
    )
    return [per_sample[n].detach().pow(2).sum(0) for n in params]


def compute_fisher(
    model: DepthModel,
    adapter: DatasetAdapter,
    ctx: StageContext,
    *,
    mode: FisherMode = "per_sample",
    batch_size: int | None = None,
    max_samples: int | None = None,
    backend: FisherBackend = "auto",
    desc: str = "fisher",
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Diagonal empirical Fisher of ``ctx.loss_fn`` over ``adapter``'s training samples, for the
    parameters ``model.depth_parameters()``, at the model's current weights.

    * ``mode="per_sample"``: ``F = 1/N sum_i (d L_i / d theta)^2``, ``L_i`` the loss of sample i
      alone (the empirical Fisher). ``backend`` ``"vmap"`` computes a whole batch's per-sample
      gradients with ``torch.func.vmap(grad(...))``; ``"loop"`` runs one backward per sample
      (for models whose forward leaves torch, e.g. a scipy scaffold); ``"auto"`` tries vmap on the
      first batch and falls back to the loop with a warning.
    * ``mode="per_batch"``: ``F = 1/N sum_b (d Lbar_b / d theta)^2``, ``Lbar_b`` the batch-mean
      loss (the official code's normalisation: squared batch gradients over the dataset size).

    Samples are full frames (``ctx.make_batch``; no crop, no augmentation), in index order; with
    ``max_samples`` a seeded random subset (``derive_seed(seed, "fisher", stage, dataset)``). The
    model is put in eval mode for the pass (batch-norm statistics untouched) and restored after.
    Returns ``(fisher, info)`` with ``info = {"samples", "mode", "backend"}``.
    """
    n_total = adapter.num_train()
    indices = list(range(n_total))
    if max_samples is not None and max_samples < n_total:
        g = torch.Generator().manual_seed(derive_seed(ctx.seed, "fisher", ctx.stage, adapter.name))
        indices = sorted(torch.randperm(n_total, generator=g)[:max_samples].tolist())
    if not indices:
        raise ValueError(f"dataset {adapter.name!r} has no training samples for the Fisher pass")
    bs = batch_size or ctx.batch_size
    chunks = [indices[i : i + bs] for i in range(0, len(indices), bs)]
    params = named_depth_parameters(model)
    plist = list(params.values())
    acc = [torch.zeros_like(p, memory_format=torch.contiguous_format) for p in plist]
    wrapper = _LossOfSample(model, ctx.loss_fn)
    used = "batch" if mode == "per_batch" else backend
    if used == "auto" and not getattr(model, "supports_vmap", True):
        used = "loop"  # the model says vmap cannot trace it: do not try
    was_training = model.training
    model.eval()
    try:
        for chunk in with_progress(ctx, chunks, desc=f"{desc} {adapter.name}", total=len(chunks)):
            batch = ctx.make_batch(adapter, chunk)
            if mode == "per_batch":
                grads = _grads(ctx.loss_fn(model, batch)[0], plist)
                torch._foreach_addcmul_(acc, grads, grads)
                continue
            if used in ("auto", "vmap"):
                try:
                    squares = _per_sample_vmap(wrapper, params, batch, None)
                except Exception as exc:  # noqa: BLE001 - any vmap failure means "not vmap-able"
                    if used == "vmap":
                        raise
                    warnings.warn(
                        f"{desc}: model {type(model).__name__} does not support torch.func.vmap "
                        f"({type(exc).__name__}: {str(exc)[:200]}); computing per-sample gradients "
                        "with one backward pass per sample",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                    used = "loop"
                else:
                    used = "vmap"
                    torch._foreach_add_(acc, squares)
                    continue
            for i in range(len(batch)):
                grads = _grads(ctx.loss_fn(model, slice_batch(batch, i, i + 1))[0], plist)
                torch._foreach_addcmul_(acc, grads, grads)
    finally:
        model.train(was_training)
    torch._foreach_div_(acc, float(len(indices)))
    fisher = {name: t for name, t in zip(params, acc)}
    return fisher, {"samples": len(indices), "mode": mode, "backend": used}
