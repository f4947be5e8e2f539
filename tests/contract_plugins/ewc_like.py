"""A minimal EWC, written as a third-party plugin would be: it imports nothing from uncle-bench
but :mod:`uncle_bench.api`.

After each stage: the diagonal Fisher of that stage's data (``compute_fisher``, summed over
stages). During a later stage: ``lambda_ewc * ewc_penalty(theta, theta*, F)`` with the anchor
``theta*`` the depth parameters at the start of the stage (a ``snapshot``). Between stages only
the Fisher is state: the anchor is the model the runner restores.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from pydantic import Field

from uncle_bench.api import (
    CLStrategy,
    StageContext,
    StrategyParams,
    check_tensors_match,
    compute_fisher,
    ewc_penalty,
    hookimpl,
    named_depth_parameters,
    require,
    snapshot,
    to_cpu,
    to_device,
)


class EWCLikeParams(StrategyParams):
    lambda_ewc: float = Field(1.0, ge=0.0, description="weight of the EWC penalty")
    fisher_samples: int | None = Field(
        4, ge=1, description="samples of the Fisher pass (a seeded subset); None = all"
    )


class EWCLike(CLStrategy):
    """Elastic Weight Consolidation in a few lines (see the module docstring)."""

    name = "ewc-like"
    Params = EWCLikeParams

    def __init__(self, params=None):
        super().__init__(params)
        self.fisher: dict[str, torch.Tensor] | None = None
        self._anchor: dict[str, torch.Tensor] | None = None
        self._params: dict[str, torch.nn.Parameter] = {}

    def before_stage(self, ctx: StageContext) -> None:
        self._params = named_depth_parameters(ctx.model)
        if self.fisher is not None:
            check_tensors_match(self.fisher, self._params, "fisher", self.name)
            self.fisher = to_device(self.fisher, ctx.device)
        self._anchor = snapshot(self._params)

    def loss_terms(self, batches, depths, ctx: StageContext) -> dict[str, torch.Tensor]:
        if self.fisher is None:
            return {}
        penalty = ewc_penalty(self._params, self._anchor, self.fisher)
        return {"ewc": self.params.lambda_ewc * penalty}

    def after_stage(self, ctx: StageContext) -> None:
        fisher, _info = compute_fisher(ctx.model, ctx.dataset, ctx,
                                       max_samples=self.params.fisher_samples)
        if self.fisher is not None:
            fisher = {name: self.fisher[name] + f for name, f in fisher.items()}
        self.fisher, self._anchor, self._params = fisher, None, {}

    def state_dict(self) -> dict[str, Any]:
        return {"fisher": to_cpu(self.fisher)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        require(state, ("fisher",), self.name)
        self.fisher = to_cpu(state["fisher"])


@hookimpl
def uncle_bench_register_strategies(register):
    register(EWCLike.name, EWCLike, "a minimal EWC (contract-suite example)")
