"""Parameter importance for regularisation strategies: the diagonal empirical Fisher of the
unsupervised loss (:func:`compute_fisher`) and the EWC penalty (:func:`ewc_penalty`).
"""

from __future__ import annotations

import warnings
from typing import Any, Literal, Mapping

import torch
from torch import nn

from uncle_bench.core.interfaces import DatasetAdapter, DepthModel, StageContext
from uncle_bench.core.params import named_depth_parameters
from uncle_bench.core.samples import Batch, batch_tensors, slice_batch
from uncle_bench.core.seeding import derive_seed
from uncle_bench.ops.host import recording, replaying

__all__ = ["FisherMode", "FisherBackend", "compute_fisher", "ewc_penalty"]

#: how :func:`compute_fisher` estimates the Fisher: mean squared per-sample gradients, or the
#: official squared batch-mean gradients over the dataset size
FisherMode = Literal["per_sample", "per_batch"]
#: how per-sample gradients are taken: ``torch.func.vmap``, one backward per sample, or ``auto``
#: (vmap, falling back to the loop)
FisherBackend = Literal["auto", "vmap", "loop"]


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
        n = len(self.names)
        parts = {name: t.unsqueeze(0) for name, t in zip(self.names, tensors[:n])}
        batch = Batch(dataset=self.dataset, **parts)
        if len(tensors) == n:
            return self._loss_fn(self.model, batch)[0]
        with replaying([t.unsqueeze(0) for t in tensors[n:]]):  # the recorded host values
            return self._loss_fn(self.model, batch)[0]


def _grads(loss: torch.Tensor, params: list[torch.Tensor]) -> list[torch.Tensor]:
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    return [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params)]


def _record_host_values(wrapper: _LossOfSample, batch: Batch) -> list[torch.Tensor]:
    """The host values (:mod:`uncle_bench.ops.host`) of the loss of ``batch``, computed once for
    the whole batch (no gradients), each ``(N, ...)``."""
    with torch.no_grad(), recording() as tape:
        wrapper._loss_fn(wrapper.model, batch)
    for i, value in enumerate(tape.values):
        if value.dim() == 0 or value.shape[0] != len(batch):
            raise RuntimeError(
                f"host value #{i + 1} has shape {tuple(value.shape)}; a per-sample replay needs "
                f"the batch ({len(batch)}) as its first dimension"
            )
    return tape.values


def _per_sample_vmap(wrapper: _LossOfSample, params: dict[str, torch.Tensor], batch: Batch,
                     chunk_size: int | None, host: bool = False) -> list[torch.Tensor]:
    """Sum over the samples of ``batch`` of the squared per-sample gradients (torch.func). With
    ``host``, the model's host values are recorded on the batch first and replayed per sample."""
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
    if host:
        inputs += tuple(_record_host_values(wrapper, batch))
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
      gradients with ``torch.func.vmap(grad(...))``; ``"loop"`` runs one backward per sample;
      ``"auto"`` tries vmap on the first batch and falls back to the loop (with a warning unless
      the model says ``supports_vmap = False``). For a model whose forward leaves torch
      (``supports_vmap = False``, e.g. a SciPy scaffold) vmap first runs the loss once on the
      whole batch without gradients, recording the values computed outside torch
      (:func:`uncle_bench.ops.host.host_value`), and replays each sample's slice inside vmap.
      Vmap and loop agree to float32 rounding (a different reduction order), not bit for bit.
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
    host = not getattr(model, "supports_vmap", True)  # vmap needs the recorded host values
    was_training = model.training
    model.eval()
    try:
        for chunk in ctx.progress(chunks, desc=f"{desc} {adapter.name}", total=len(chunks)):
            batch = ctx.make_batch(adapter, chunk)
            if mode == "per_batch":
                grads = _grads(ctx.loss_fn(model, batch)[0], plist)
                torch._foreach_addcmul_(acc, grads, grads)
                continue
            if used in ("auto", "vmap"):
                try:
                    squares = _per_sample_vmap(wrapper, params, batch, None, host)
                except Exception as exc:  # noqa: BLE001 - any vmap failure means "not vmap-able"
                    if used == "vmap":
                        raise
                    if not host:  # a model that declared it leaves torch falls back quietly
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
