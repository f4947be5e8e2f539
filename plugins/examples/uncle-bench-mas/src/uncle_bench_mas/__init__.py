"""MAS: Memory Aware Synapses (Aljundi, Babiloni, Elhoseiny, Rohrbach and Tuytelaars, ECCV 2018),
an uncle-bench strategy plugin written as a third-party package: it imports nothing from
uncle-bench but :mod:`uncle_bench.api` (plus torch and pydantic).

MAS measures how sensitive the learned function is to each parameter, with no labels and no loss:
after stage k, over that stage's training samples x_1..x_N (full frames, model in eval mode, at
the stage's final weights),

    Omega_k = 1/N sum_i | d ||f(x_i)||^2 / d theta |

where ``f(x_i)`` is the predicted depth map of sample i (metres) and ``||.||^2`` its squared L2
norm over the pixels (``output_norm="mean"`` divides it by the number of pixels, so that the
importance does not grow with the resolution). The gradient is taken per sample, then its absolute
value is averaged (the paper's "global" MAS). Importance is accumulated over stages,
``Omega <- omega_decay * Omega + Omega_k`` (default ``omega_decay=1``: a sum, every earlier
dataset stays protected), and during stage k >= 2 the loss gets

    mas = lambda_mas / 2 * sum_j Omega_j (theta_j - theta*_j)^2

over the depth network's parameters (``model.depth_parameters()``; the pose network is not
regularised), with the anchor ``theta*`` the weights at the start of the stage. Stage 1 (the
sequence's first dataset) has no earlier model, so no term.

State: the accumulated ``omega`` (CPU tensors by parameter name), the stages it covers and, while
a stage is in progress, the anchor (so a mid-stage state resumes exactly). Between stages the
anchor is the model the runner restores from its stage checkpoint. Everything in the state is a
tensor or a plain container, so a stage checkpoint loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from typing import Any, Literal, Mapping

import torch
from pydantic import Field

from uncle_bench.api import (
    CLStrategy,
    StageContext,
    StrategyParams,
    check_tensors_match,
    ewc_penalty,
    hookimpl,
    named_depth_parameters,
    require,
    seeded_generator,
    snapshot,
    to_cpu,
    to_device,
)

__version__ = "0.1.0"
__all__ = ["MAS", "MASParams", "mas_importance", "__version__"]

STATE_VERSION = 1


class MASParams(StrategyParams):
    """Hyper-parameters of :class:`MAS`."""

    lambda_mas: float = Field(
        1.0, ge=0.0, description="weight lambda of the penalty lambda/2 sum Omega (theta - theta*)^2"
    )
    output_norm: Literal["sum", "mean"] = Field(
        "sum",
        description="||f(x)||^2 as the sum of the squared depths over the pixels (the paper) or "
        "their mean (independent of the resolution)",
    )
    omega_decay: float = Field(
        1.0, ge=0.0, le=1.0,
        description="Omega <- decay * Omega + Omega_stage after each stage (1: sum over stages, "
        "0: the latest stage only)",
    )
    mas_samples: int | None = Field(
        None, ge=1,
        description="cap on the training samples of the importance pass (a seeded subset); "
        "None = all",
    )


def mas_importance(model, adapter, ctx: StageContext, *, output_norm: str = "sum",
                   max_samples: int | None = None) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``Omega = 1/N sum_i |d ||f(x_i)||^2 / d theta|`` over ``adapter``'s training samples for
    the depth parameters of ``model``, at its current weights (see the module docstring).

    Samples are full frames (``ctx.make_batch``), one at a time, in index order; with
    ``max_samples`` a seeded subset (``seeded_generator(ctx.seed, "mas", ctx.stage, name)``). The
    model is in eval mode for the pass (restored after); parameter ``.grad`` is not touched.
    Returns ``(omega, info)`` with ``info = {"stage", "dataset", "samples", "output_norm"}``.
    """
    n_total = adapter.num_train()
    indices = list(range(n_total))
    if max_samples is not None and max_samples < n_total:
        g = seeded_generator(ctx.seed, "mas", ctx.stage, adapter.name)
        indices = sorted(torch.randperm(n_total, generator=g)[:max_samples].tolist())
    if not indices:
        raise ValueError(f"mas: dataset {adapter.name!r} has no training samples")
    params = {n: p for n, p in named_depth_parameters(model).items() if p.requires_grad}
    omega = {n: torch.zeros_like(p) for n, p in params.items()}
    was_training = model.training
    model.eval()
    try:
        with torch.enable_grad():
            for i in ctx.progress(indices, desc="mas importance", total=len(indices)):
                batch = ctx.make_batch(adapter, [i])
                depth = model.forward_depth(batch.image, batch.sparse_depth, batch.validity,
                                            batch.intrinsics)
                squared = depth.pow(2)
                norm = squared.sum() if output_norm == "sum" else squared.mean()
                grads = torch.autograd.grad(norm, list(params.values()), allow_unused=True)
                for (name, _p), grad in zip(params.items(), grads):
                    if grad is not None:
                        omega[name] += grad.abs()
    finally:
        model.train(was_training)
    omega = {n: (o / len(indices)).detach() for n, o in omega.items()}
    info = {"stage": ctx.stage, "dataset": adapter.name, "samples": len(indices),
            "output_norm": output_norm}
    return omega, info


class MAS(CLStrategy):
    """Memory Aware Synapses: an unsupervised, output-sensitivity importance weighting of a
    quadratic penalty (see the module docstring)."""

    name = "mas"
    Params = MASParams

    def __init__(self, params=None):
        super().__init__(params)
        self.omega: dict[str, torch.Tensor] | None = None
        self.omega_stages: list[int] = []
        self.omega_info: list[dict[str, Any]] = []
        self._stage: int | None = None  # the stage in progress
        self._anchor: dict[str, torch.Tensor] | None = None
        self._pending: dict[str, Any] | None = None  # a mid-stage state not yet bound to a model
        self._model = None
        self._params: dict[str, torch.nn.Parameter] = {}

    # -- lifecycle -----------------------------------------------------------------------------

    def before_stage(self, ctx: StageContext) -> None:
        self._bind(ctx)

    def _bind(self, ctx: StageContext) -> None:
        params = named_depth_parameters(ctx.model)
        pending = self._pending if self._pending and self._pending["stage"] == ctx.stage else None
        self._pending = None
        if self.omega is not None:
            check_tensors_match(self.omega, params, "omega", self.name)
            self.omega = to_device(self.omega, ctx.device)
        if pending is not None:
            check_tensors_match(pending["anchor"], params, "anchor", self.name)
            self._anchor = to_device(pending["anchor"], ctx.device)
        else:
            self._anchor = snapshot(params)
        self._stage, self._model, self._params = ctx.stage, ctx.model, params

    def _ensure(self, ctx: StageContext) -> None:
        if self._stage == ctx.stage:
            if self._model is not ctx.model:  # the same stage on another model object
                self._model, self._params = ctx.model, named_depth_parameters(ctx.model)
            return
        if self._pending is not None and self._pending["stage"] == ctx.stage:
            self._bind(ctx)  # a mid-stage state loaded into a fresh instance
            return
        raise RuntimeError(f"strategy {self.name!r}: before_stage() was not called for stage "
                           f"{ctx.stage}")

    def loss_terms(self, batches, depths, ctx: StageContext) -> dict[str, torch.Tensor]:
        self._ensure(ctx)
        if self.omega is None:
            return {}
        return {"mas": self.params.lambda_mas * ewc_penalty(self._params, self._anchor, self.omega)}

    def after_stage(self, ctx: StageContext) -> None:
        self._ensure(ctx)
        omega, info = mas_importance(ctx.model, ctx.dataset, ctx,
                                     output_norm=self.params.output_norm,
                                     max_samples=self.params.mas_samples)
        if self.omega is None:
            self.omega = omega
        else:
            check_tensors_match(self.omega, omega, "omega", self.name)
            decay = self.params.omega_decay
            self.omega = {n: decay * self.omega[n].to(o.device) + o for n, o in omega.items()}
        self.omega_stages.append(ctx.stage)
        self.omega_info.append(info)
        self._stage, self._anchor, self._model, self._params = None, None, None, {}

    # -- state ---------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        if self._stage is not None:
            in_stage = {"stage": self._stage, "anchor": to_cpu(self._anchor)}
        else:
            in_stage = self._pending
        return {
            "version": STATE_VERSION,
            "omega": to_cpu(self.omega),
            "omega_stages": list(self.omega_stages),
            "omega_info": [dict(i) for i in self.omega_info],
            "in_stage": in_stage,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(state, ("version", "omega", "omega_stages", "omega_info", "in_stage"), self.name)
        if state["version"] != STATE_VERSION:
            raise ValueError(f"strategy {self.name!r}: state version {state['version']} is not "
                             f"{STATE_VERSION}")
        omega = state["omega"]
        if omega is not None:
            if not isinstance(omega, Mapping) or not all(
                isinstance(t, torch.Tensor) for t in omega.values()
            ):
                raise ValueError(f"strategy {self.name!r}: state['omega'] must map names to tensors")
            omega = {n: t.detach().clone() for n, t in omega.items()}
        in_stage = state["in_stage"]
        if in_stage is not None:
            require(in_stage, ("stage", "anchor"), f"{self.name} (in_stage)")
            in_stage = {"stage": int(in_stage["stage"]),
                        "anchor": {n: t.detach().clone() for n, t in in_stage["anchor"].items()}}
        self.omega = omega
        self.omega_stages = list(state["omega_stages"])
        self.omega_info = [dict(i) for i in state["omega_info"]]
        self._stage, self._anchor, self._model, self._params = None, None, None, {}
        self._pending = in_stage


@hookimpl
def uncle_bench_register_strategies(register):
    register(MAS.name, MAS, "Memory Aware Synapses (Aljundi et al. 2018): |d||f(x)||^2/d theta| "
             "importance, quadratic penalty")
