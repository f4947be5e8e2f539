"""One stage of unsupervised training under a continual-learning strategy.

A step is: the next batch of triplets -> ``strategy.transform_batches`` -> for each batch the
unsupervised loss (photometric + sparse depth + smoothness, :func:`uncle_bench.ops.losses.unsupervised_loss`)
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

from uncle_bench.core.interfaces import CLStrategy, DepthModel, StageContext, as_progress
from uncle_bench.engine.config import TrainConfig
from uncle_bench.engine.optim import lr_at_step, set_lr, total_steps
from uncle_bench.engine.stream import BatchStream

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


@dataclass
class StageLog:
    steps: int = 0
    loss_history: list[tuple[int, dict[str, float]]] = field(default_factory=list)


def _step(model: DepthModel, strategy: CLStrategy, ctx: StageContext, batch, optimizer,
          running: dict[str, torch.Tensor]) -> None:
    """One optimizer step; adds its loss terms (on the device) to ``running``."""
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


def _read_out(model: DepthModel, ctx: StageContext, running: dict[str, torch.Tensor], since: int,
              step: int, warned: bool) -> tuple[dict[str, float], bool]:
    """The mean loss terms of the last ``since`` steps (the one host sync); raises on a
    non-finite loss and warns once per stage of a collapse. Returns ``(values, warned)``."""
    values = {k: float(v) / since for k, v in running.items()}
    if not math.isfinite(values["total"]):
        bad = sorted(k for k, v in values.items() if not math.isfinite(v))
        raise FloatingPointError(
            f"stage {ctx.stage} ({ctx.dataset.name}), steps {step + 2 - since}-{step + 1}: "
            f"the loss is not finite (terms {', '.join(bad)}); model {model.name!r} "
            "diverged. The finished stages are kept; try a lower learning rate."
        )
    if values["saturated"] > SATURATION_WARNING and not warned:
        warned = True
        warnings.warn(
            f"stage {ctx.stage} ({ctx.dataset.name}), steps up to {step + 1}: "
            f"{100 * values['saturated']:.1f} % of the predicted pixels are at the output "
            f"bounds {model.prediction_range} of model {model.name!r} (averaged over the "
            "last log interval); the model has probably collapsed to a bound (a clamp "
            "without gradient, or a step too large). Try a lower learning rate.",
            CollapseWarning,
            stacklevel=3,
        )
    return values, warned


def train_stage(
    model: DepthModel,
    strategy: CLStrategy,
    ctx: StageContext,
    stream: BatchStream,
    optimizer: torch.optim.Optimizer,
    train: TrainConfig,
    progress: Callable | None = None,
    start_step: int = 0,
    should_stop: Callable[[], None] | None = None,
) -> StageLog:
    """Run optimizer steps ``start_step..`` of one stage; returns the loss read-outs.

    The stream must stand at ``start_step`` (a fresh stream at 0, or one restored with
    ``BatchStream.load_state_dict``). ``should_stop()`` is called after every step and may raise
    to end the stage there (SIGINT/SIGTERM, :mod:`uncle_bench.engine.interrupts`)."""
    n_steps = total_steps(train, stream.steps_per_epoch)
    log = StageLog()
    model.train()
    iterator = iter(stream)
    bar = as_progress(progress)(None, desc=f"stage {ctx.stage} {ctx.dataset.name}", total=n_steps,
                                initial=start_step)
    running: dict[str, torch.Tensor] = {}
    since, warned = 0, False
    ctx.step = start_step
    for step in range(start_step, n_steps):
        set_lr(optimizer, lr_at_step(train, step, stream.steps_per_epoch))
        _step(model, strategy, ctx, next(iterator).to(ctx.device), optimizer, running)
        ctx.step = step + 1
        strategy.after_step(ctx)
        since += 1
        bar.update(1)
        if since == train.log_every or step + 1 == n_steps:
            values, warned = _read_out(model, ctx, running, since, step, warned)
            log.loss_history.append((step + 1, values))
            bar.set_postfix(loss=f"{values['total']:.4f}")
            running, since = {}, 0
        if should_stop is not None:
            should_stop()
    bar.close()
    log.steps = n_steps - start_step
    return log
