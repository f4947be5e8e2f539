"""One stage of unsupervised training under a continual-learning strategy.

A step is: the next batch of triplets -> ``strategy.transform_batches`` -> for each batch the
unsupervised loss (photometric + sparse depth + smoothness, :func:`uncle_bench.losses.unsupervised_loss`)
summed over batches -> ``+ strategy.loss_terms`` -> backward -> Adam step -> ``strategy.after_step``.

The step reads no tensor value on the host: losses are accumulated on the device and copied out
only every ``train.log_every`` steps, for the progress bar. Next to the loss terms the history
holds ``saturated``: the share of the new batch's predicted pixels at the model's
``prediction_range`` bounds (within 0.1 %). An output stuck at a bound usually has no gradient
(a collapse); when more than :data:`SATURATION_WARNING` of the pixels are saturated at a log
step, a :class:`CollapseWarning` names the stage and the step (once per stage). A loss that is
not finite at a log step raises ``FloatingPointError`` naming the stage and the steps.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Callable

import torch

from uncle_bench.config import TrainConfig
from uncle_bench.data import BatchStream
from uncle_bench.interfaces import CLStrategy, DepthModel, StageContext

#: share of saturated output pixels above which training warns of a collapse
SATURATION_WARNING = 0.5
_BOUND_TOLERANCE = 1e-3


class CollapseWarning(RuntimeWarning):
    """Most predicted pixels sit at the model's output bounds (see the module docstring)."""


def saturated_share(model: DepthModel, depth: torch.Tensor) -> torch.Tensor:
    """Share (0-d tensor, on the device) of ``depth`` pixels within 0.1 % of the bounds of
    ``model.prediction_range``."""
    lo, hi = model.prediction_range
    depth = depth.detach()
    at_bound = (depth <= lo * (1 + _BOUND_TOLERANCE)) | (depth >= hi * (1 - _BOUND_TOLERANCE))
    return at_bound.float().mean()


def make_optimizer(model: DepthModel, train: TrainConfig) -> torch.optim.Optimizer:
    """Adam over the depth and the pose parameters (two groups, one learning rate), as the
    official code does with its two Adam optimizers."""
    groups = [
        {"params": model.depth_parameters(), "weight_decay": train.weight_decay_depth, "name": "depth"},
        {"params": model.pose_parameters(), "weight_decay": train.weight_decay_pose, "name": "pose"},
    ]
    groups = [g for g in groups if g["params"]]
    return torch.optim.Adam(groups, lr=train.schedule[0].lr)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


@dataclass
class StageLog:
    steps: int = 0
    loss_history: list[tuple[int, dict[str, float]]] = field(default_factory=list)


def total_steps(train: TrainConfig, steps_per_epoch: int) -> int:
    return train.length if train.unit == "steps" else train.length * steps_per_epoch


def train_stage(
    model: DepthModel,
    strategy: CLStrategy,
    ctx: StageContext,
    stream: BatchStream,
    optimizer: torch.optim.Optimizer,
    train: TrainConfig,
    progress: Callable | None = None,
    start_step: int = 0,
) -> StageLog:
    """Run the optimizer steps of one stage; returns the loss read-outs."""
    n_steps = total_steps(train, stream.steps_per_epoch)
    log = StageLog()
    model.train()
    iterator = iter(stream)
    bar = None
    if progress is not None:
        desc = f"stage {ctx.stage} {ctx.dataset.name}"
        bar = progress(None, desc=desc, total=n_steps, initial=start_step)
    running: dict[str, torch.Tensor] = {}
    since = 0
    warned = False
    ctx.step = start_step
    for step in range(start_step, n_steps):
        position = step if train.unit == "steps" else step // stream.steps_per_epoch
        set_lr(optimizer, train.lr_at(position))
        batch = next(iterator).to(ctx.device)
        batches = strategy.transform_batches([batch], ctx)
        total = None
        depths = []
        for b in batches:
            loss, terms, depth = ctx.loss_fn(model, b)
            depths.append(depth)
            total = loss if total is None else total + loss
            for name, value in terms.items():
                running[name] = running.get(name, 0) + value.detach()
        running["saturated"] = running.get("saturated", 0) + saturated_share(model, depths[0])
        extra = strategy.loss_terms(batches, depths, ctx)
        for name, value in extra.items():
            total = total + value
            running[name] = running.get(name, 0) + value.detach()
        running["total"] = running.get("total", 0) + total.detach()
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        ctx.step = step + 1
        strategy.after_step(ctx)
        since += 1
        if bar is not None:
            bar.update(1)
        if since == train.log_every or step + 1 == n_steps:
            values = {k: float(v) / since for k, v in running.items()}  # the one host sync
            if not math.isfinite(values["total"]):
                bad = sorted(k for k, v in values.items() if not math.isfinite(v))
                raise FloatingPointError(
                    f"stage {ctx.stage} ({ctx.dataset.name}), steps {step + 2 - since}-{step + 1}: "
                    f"the loss is not finite (terms {', '.join(bad)}); model {model.name!r} "
                    "diverged. The finished stages are kept; try a lower learning rate."
                )
            log.loss_history.append((step + 1, values))
            if values["saturated"] > SATURATION_WARNING and not warned:
                warned = True
                warnings.warn(
                    f"stage {ctx.stage} ({ctx.dataset.name}), steps up to {step + 1}: "
                    f"{100 * values['saturated']:.1f} % of the predicted pixels are at the output "
                    f"bounds {model.prediction_range} of model {model.name!r} (averaged over the "
                    "last log interval); the model has probably collapsed to a bound (a clamp "
                    "without gradient, or a step too large). Try a lower learning rate.",
                    CollapseWarning,
                    stacklevel=2,
                )
            if bar is not None:
                bar.set_postfix(loss=f"{values['total']:.4f}")
            running, since = {}, 0
    if bar is not None:
        bar.close()
    log.steps = n_steps - start_step
    return log
