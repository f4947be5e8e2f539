"""Stage identity: the hash of everything a stage's result depends on.

``stage_key`` chains: the previous stage's key plus this stage's model, strategy, training and
loss settings, the seed and the dataset's fingerprint. Equal keys mean equal results (on one
torch build and thread count), so a key can name a cached stage.
"""

from __future__ import annotations

from uncle_bench.core.interfaces import DatasetAdapter
from uncle_bench.engine.config import RunConfig, stable_hash

__all__ = ["stage_key", "untrained_key"]


def stage_key(previous: str, config: RunConfig, adapter: DatasetAdapter, stage: int) -> str:
    ident = config.identity()
    return stable_hash(
        {
            "previous": previous,
            "stage": stage,
            "model": ident["model"],
            "strategy": ident["strategy"],
            "train": ident["train"],
            "loss": ident["loss"],
            "seed": config.seed,
            "dataset": adapter.fingerprint(),
        }
    )


def untrained_key(config: RunConfig) -> str:
    """The key of stage 0 (the untrained model)."""
    return stable_hash({"untrained": config.identity()["model"], "seed": config.seed})
