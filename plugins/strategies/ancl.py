"""ANCL: Auxiliary Network Continual Learning (paper §3, "Auxiliary Network Continual Learning").

At the start of stage k >= 2 a main network (the run's model) and an auxiliary network (a full
copy: depth and pose nets) are both the model after stage k-1. During the stage:

* the auxiliary network is trained on the new batch with the unsupervised loss alone and its own
  Adam optimizer (``ctx.make_optimizer``; learning rate following the run's schedule), one step per
  main step, in ``after_step`` (after the main backward, so no graph is shared and no gradient of
  the main loss reaches it);
* the main network gets
  ``L_ancl = lambda_ewc * 1/2 sum_i F_i (theta_i - theta*_i)^2
  + lambda_aux * 1/2 sum_i F_i (theta_i - theta_aux,i)^2``
  (depth parameters; ``theta_aux`` is detached), reported as terms ``ancl_ewc`` and ``ancl_aux``.
  ``theta_aux`` at step t is the auxiliary network after t auxiliary steps.

The Fisher ``F`` is EWC's (same estimate, same accumulation across stages, computed for the main
network after each stage; see :mod:`.ewc`). ``aux_fisher`` chooses the Fisher of the second term:
``"previous"`` (default) uses the same ``F`` in both terms, as the paper's equation does;
``"auxiliary"`` uses a running mean over the stage of the auxiliary network's squared (per-batch)
training gradients, one reading of "the Fisher is estimated for both the main and auxiliary
models during continual training".

Not copied from the official code: its auxiliary optimizers are both built over the auxiliary
*pose* parameters, so the auxiliary depth net never moves and ANCL equals EWC (with the penalty
counted three times). Its behaviour is available as ``ewc`` with ``lambda_ewc=3,
fisher_mode="per_batch", fisher_decay=0``.

State: EWC's, plus while a stage is in progress the auxiliary weights, its optimizer state and the
auxiliary-Fisher sums. Between stages nothing more is needed (the auxiliary network restarts from
the restored model).
"""

from __future__ import annotations

import copy
from typing import Any, Literal, Mapping

import torch
from pydantic import Field

from uncle_bench.api import (
    StageContext,
    ewc_penalty,
    named_depth_parameters,
    require,
    to_cpu,
    to_device,
    trainable_copy,
)

from .ewc import EWC, FisherParams


class ANCLParams(FisherParams):
    lambda_ewc: float = Field(1.0, ge=0.0, description="weight of the EWC term towards theta* (paper: 1)")
    lambda_aux: float = Field(0.5, ge=0.0, description="weight of the EWC term towards theta_aux (paper: 0.5)")
    aux_fisher: Literal["previous", "auxiliary"] = Field(
        "previous",
        description="Fisher of the auxiliary term: the previous tasks' F (paper's equation) or a running "
        "estimate from the auxiliary network's training gradients",
    )


class ANCL(EWC):
    """Auxiliary Network Continual Learning; the module docstring lists the choices."""

    name = "ancl"
    Params = ANCLParams
    _in_stage_keys = ("stage", "anchor", "aux_model", "aux_optimizer", "aux_fisher_sum", "aux_steps")
    #: its step hooks do nothing in stage 1 (no auxiliary network before stage 2; EWC's hooks)
    first_observed_stage = 2

    def __init__(self, params=None):
        super().__init__(params)
        self.aux = None
        self.aux_optimizer: torch.optim.Optimizer | None = None
        self._aux_fisher_sum: dict[str, torch.Tensor] | None = None
        self._aux_steps = 0
        self._aux_params: dict[str, torch.nn.Parameter] = {}
        self._new_batch = None

    def _begin_extra(self, ctx: StageContext, pending: Mapping[str, Any] | None) -> None:
        self.aux, self.aux_optimizer, self._aux_fisher_sum, self._aux_steps = None, None, None, 0
        if self.fisher is None:  # stage 1: no previous model to start from
            return
        aux = trainable_copy(ctx.model)
        optimizer = ctx.make_optimizer(aux.depth_parameters() + aux.pose_parameters())
        if pending is not None and pending.get("aux_model") is not None:
            aux.load_state_dict(pending["aux_model"])
            optimizer.load_state_dict(pending["aux_optimizer"])
            self._aux_fisher_sum = to_device(pending["aux_fisher_sum"], ctx.device)
            self._aux_steps = int(pending["aux_steps"])
        self.aux, self.aux_optimizer = aux, optimizer
        self._aux_params = named_depth_parameters(aux)

    def transform_batches(self, batches, ctx: StageContext):
        self._new_batch = batches[0]
        return batches

    def aux_fisher(self) -> dict[str, torch.Tensor]:
        if self.params.aux_fisher == "previous":
            return self.fisher
        if self._aux_fisher_sum is None or self._aux_steps == 0:
            return {n: torch.zeros_like(f) for n, f in self.fisher.items()}
        return {n: s / self._aux_steps for n, s in self._aux_fisher_sum.items()}

    def loss_terms(self, batches, depths, ctx: StageContext) -> dict[str, torch.Tensor]:
        self._ensure(ctx)
        if self.fisher is None or self.aux is None:
            return {}
        params = self._params
        aux_target = {n: p.detach() for n, p in self._aux_params.items()}
        return {
            "ancl_ewc": self.params.lambda_ewc * ewc_penalty(params, self._anchor, self.fisher),
            "ancl_aux": self.params.lambda_aux * ewc_penalty(params, aux_target, self.aux_fisher()),
        }

    def after_step(self, ctx: StageContext) -> None:
        self._ensure(ctx)
        batch, self._new_batch = self._new_batch, None
        if self.aux is None or batch is None:
            return
        lr = ctx.lr_at(ctx.step - 1) if ctx.lr_at is not None else None
        if lr is not None:
            for group in self.aux_optimizer.param_groups:
                group["lr"] = lr
        self.aux_optimizer.zero_grad(set_to_none=True)
        loss = ctx.loss_fn(self.aux, batch)[0]
        loss.backward()
        if self.params.aux_fisher == "auxiliary":
            named = self._aux_params
            grads = [torch.zeros_like(p) if p.grad is None else p.grad.detach() for p in named.values()]
            if self._aux_fisher_sum is None:
                self._aux_fisher_sum = {n: g.pow(2) for n, g in zip(named, grads)}
            else:
                torch._foreach_addcmul_(list(self._aux_fisher_sum.values()), grads, grads)
        self._aux_steps += 1
        self.aux_optimizer.step()

    def after_stage(self, ctx: StageContext) -> None:
        super().after_stage(ctx)
        self.aux, self.aux_optimizer, self._aux_fisher_sum, self._aux_steps = None, None, None, 0
        self._aux_params = {}

    def _in_stage_state(self) -> dict[str, Any] | None:
        state = super()._in_stage_state()
        if self._stage is None or state is None:
            return state
        state.update(
            aux_model=None if self.aux is None else to_cpu(self.aux.state_dict()),
            aux_optimizer=None if self.aux_optimizer is None else copy.deepcopy(self.aux_optimizer.state_dict()),
            aux_fisher_sum=to_cpu(self._aux_fisher_sum),
            aux_steps=self._aux_steps,
        )
        return state

    def _load_extra(self, state: Mapping[str, Any]) -> None:
        in_stage = state["in_stage"]
        if in_stage is not None and in_stage.get("aux_model") is not None:
            require(in_stage, ("aux_optimizer",), f"{self.name} (in_stage)")
        self.aux, self.aux_optimizer, self._aux_fisher_sum, self._aux_steps = None, None, None, 0
