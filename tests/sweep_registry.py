"""The registry the sweep tests' workers load (``registry: sweep_registry:registry`` in a grid):
the tiny contract datasets and model with the built-in strategies."""

from __future__ import annotations

from uncle_bench.api.testing import contract_registry


def registry(**extra):
    from uncle_bench_plugins.strategies.ewc import EWC
    from uncle_bench_plugins.strategies.finetune import Finetune
    from uncle_bench_plugins.strategies.replay import Replay

    return contract_registry(strategies={"finetune": Finetune, "ewc": EWC, "replay": Replay,
                                         **extra},
                             sequences={"tiny-ab": ["tiny-a", "tiny-b"]})


def failing_registry():
    """Like :func:`registry`, plus a strategy that fails in stage 2 (``broken``)."""
    from uncle_bench.api import CLStrategy, StrategyParams

    class _Params(StrategyParams):
        """none"""

    class Broken(CLStrategy):
        """Fails at the start of stage 2."""

        name = "broken"
        Params = _Params
        first_changed_stage = 2

        def before_stage(self, ctx):
            if ctx.stage == 2:
                raise RuntimeError("broken strategy: stage 2 refused")

    return registry(broken=Broken)
