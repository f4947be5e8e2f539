"""LwF: Learning without Forgetting (paper §3, "Learning without Forgetting").

At the start of stage k >= 2 a frozen copy ``f_theta*`` of the model (the model after stage k-1,
eval mode, no gradients) is made. Each step adds

    L_lwf = lambda_lwf * mean_{n,h,w} (f_theta(I, z) - f_theta*(I, z))^2

on the new data (the step's first batch): an unmasked pixel MSE in metric depth (m^2), the teacher
run under ``torch.no_grad()`` on the same input as the student. ``lambda_lwf = 0.5`` (paper; the
official scripts use 1.0).

Differences from the official code (not copied): its teacher sees the clean input while the
student sees the augmented one (the harness does not augment, so both see the same input); it runs
the teacher with gradients enabled (wasted memory); for FusionNet it concatenates the frozen
ScaffNet prior into the MSE, halving the depth term. Here the MSE is over the depth prediction only.
The teacher is in eval mode (batch-norm running statistics), the student in train mode, as in the
official code.

State: while a stage is in progress, the frozen weights (so a mid-stage state resumes exactly);
between stages nothing (the frozen copy is the model the runner restores from the checkpoint).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn.functional as F
from pydantic import Field

from uncle_bench.api import CLStrategy, StageContext, StrategyParams, frozen_copy, require, to_cpu

STATE_VERSION = 1


class LwFParams(StrategyParams):
    lambda_lwf: float = Field(0.5, ge=0.0, description="weight of the distillation MSE (paper: 0.5)")


class LwF(CLStrategy):
    """Learning without Forgetting; the module docstring lists the choices."""

    name = "lwf"
    Params = LwFParams
    #: stage 1 trains as Finetuned (no earlier model or data); its after_stage still runs
    first_changed_stage = 2
    #: its step hooks do nothing in stage 1 (no frozen model: loss_terms returns {})
    first_observed_stage = 2

    def __init__(self, params=None):
        super().__init__(params)
        self.frozen = None
        self._stage: int | None = None
        self._pending: dict[str, Any] | None = None

    def before_stage(self, ctx: StageContext) -> None:
        self._begin(ctx)

    def _begin(self, ctx: StageContext) -> None:
        pending = self._pending if self._pending and self._pending["stage"] == ctx.stage else None
        self._pending = None
        self.frozen = None
        if ctx.stage > 1:
            frozen = frozen_copy(ctx.model)
            if pending is not None and pending["frozen_model"] is not None:
                frozen.load_state_dict(pending["frozen_model"])
            self.frozen = frozen
        self._stage = ctx.stage

    def _ensure(self, ctx: StageContext) -> None:
        if self._stage == ctx.stage:
            return
        if self._pending is not None and self._pending["stage"] == ctx.stage:
            self._begin(ctx)
            return
        raise RuntimeError(f"strategy {self.name!r}: before_stage() was not called for stage {ctx.stage}")

    def loss_terms(self, batches, depths, ctx: StageContext) -> dict[str, torch.Tensor]:
        self._ensure(ctx)
        if self.frozen is None:
            return {}
        b = batches[0]
        with torch.no_grad():
            teacher = self.frozen.forward_depth(b.image, b.sparse_depth, b.validity, b.intrinsics)
        return {"lwf": self.params.lambda_lwf * F.mse_loss(depths[0], teacher)}

    def after_stage(self, ctx: StageContext) -> None:
        self._ensure(ctx)
        self.frozen, self._stage = None, None

    def state_dict(self) -> dict[str, Any]:
        if self._stage is None:
            in_stage = self._pending
        else:
            in_stage = {
                "stage": self._stage,
                "frozen_model": None if self.frozen is None else to_cpu(self.frozen.state_dict()),
            }
        return {"version": STATE_VERSION, "in_stage": in_stage}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(state, ("version", "in_stage"), self.name)
        if state["version"] != STATE_VERSION:
            raise ValueError(f"strategy {self.name!r}: state version {state['version']} is not {STATE_VERSION}")
        in_stage = state["in_stage"]
        if in_stage is not None:
            require(in_stage, ("stage", "frozen_model"), f"{self.name} (in_stage)")
        self.frozen, self._stage = None, None
        self._pending = dict(in_stage) if in_stage is not None else None
