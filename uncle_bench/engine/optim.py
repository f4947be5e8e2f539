"""The one optimizer builder and learning-rate schedule of a run.

The official code trains the depth and the pose network with two Adam optimizers at one learning
rate; :func:`make_optimizer` is one Adam with two parameter groups (``depth``, ``pose``) and their
weight decays. :func:`adam` is the same builder for any parameters (a strategy's auxiliary
network, through ``StageContext.make_optimizer``).
"""

from __future__ import annotations

from typing import Any, Iterable

import torch

from uncle_bench.core.interfaces import DepthModel
from uncle_bench.engine.config import TrainConfig

__all__ = ["adam", "make_optimizer", "set_lr", "lr_at_step", "total_steps"]


def adam(params: Iterable[Any], lr: float) -> torch.optim.Optimizer:
    """Adam over ``params`` (tensors or parameter-group dicts) at learning rate ``lr``."""
    return torch.optim.Adam(params, lr=lr)


def make_optimizer(model: DepthModel, train: TrainConfig) -> torch.optim.Optimizer:
    """Adam over the depth and the pose parameters (two groups with their own weight decay, one
    learning rate), as the official code does with its two Adam optimizers."""
    groups = [
        {"params": model.depth_parameters(), "weight_decay": train.weight_decay_depth, "name": "depth"},
        {"params": model.pose_parameters(), "weight_decay": train.weight_decay_pose, "name": "pose"},
    ]
    return adam([g for g in groups if g["params"]], train.schedule[0].lr)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


def lr_at_step(train: TrainConfig, step: int, steps_per_epoch: int) -> float:
    """The learning rate at 0-based optimizer step ``step`` of a stage
    (:meth:`TrainConfig.lr_at_step`)."""
    return train.lr_at_step(step, steps_per_epoch)


def total_steps(train: TrainConfig, steps_per_epoch: int) -> int:
    """Optimizer steps in one stage."""
    return train.length if train.unit == "steps" else train.length * steps_per_epoch
