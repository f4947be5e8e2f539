"""Finetuned: continue training on each new dataset with the unsupervised loss alone.

The lower bound of every continual-learning table: no regulariser, no replay. The optimizer state
carries over between stages (as the official code restores it) and the learning-rate schedule
restarts at each stage.
"""

from __future__ import annotations

from uncle_bench.api import CLStrategy, StrategyParams


class FinetuneParams(StrategyParams):
    """Finetuned has no hyper-parameters."""


class Finetune(CLStrategy):
    name = "finetune"
    Params = FinetuneParams
    #: trains every stage with the unsupervised loss alone
    first_changed_stage = None
