"""One stage of unsupervised training under a continual-learning strategy.

A step is: the next batch of triplets -> ``strategy.transform_batches`` -> for each batch the
unsupervised loss (photometric + sparse depth + smoothness, :func:`uncle_bench.ops.losses.unsupervised_loss`)
summed over batches -> ``+ strategy.loss_terms`` -> backward -> Adam step -> ``strategy.after_step``.

The step reads no tensor value on the host: losses are accumulated on the device and copied out
only every ``train.log_every`` steps, for the progress bar. Next to the loss terms the history
holds ``saturated``: the share of the new batch's predicted pixels at the model's
``prediction_range`` bounds (within 0.1 %). An output stuck at a bound usually has no gradient
(a collapse); when more than :data:`SATURATION_WARNING` of the pixels are saturated at a log
step, a :class:`CollapseWarning` names the stage and the step (once per stage).

**Non-finite guard.** Each step also stacks its loss values (each batch's loss and terms, each
strategy term, the total) into one device tensor and keeps, on the device, the first step at
which one of them was NaN or infinite and those values (:class:`_FiniteGuard`: a few small
kernels per step, no host sync). A loss that is not finite at a log step (or before a mid-stage
checkpoint, which never stores a diverged state) raises :class:`NonFiniteLossError` naming the
stage, that first step, its batch (dataset and sample keys) and the terms that were not finite.

**Mid-stage checkpoints.** Every ``train.checkpoint_every`` steps (and when a SIGINT/SIGTERM
stops the stage) ``on_checkpoint(step, in_stage, loss_history)`` is called with the loop's own
state (:meth:`LoopState.state_dict`); the runner writes it with the model, optimizer, strategy,
RNG and stream state. ``train_stage(start_step=, in_stage=, loss_history=)`` continues from such
a state to the same result as an uninterrupted stage.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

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


class NonFiniteLossError(FloatingPointError):
    """A loss value was NaN or infinite. ``stage``, ``step`` (1-based: the step-th optimizer
    step of the stage), ``terms`` (``{label: value}`` of the values that were not finite) and
    ``batches`` (``[(dataset, keys)]`` of that step) say where."""

    def __init__(self, message: str, *, stage: int, step: int | None,
                 terms: Mapping[str, float] | None = None,
                 batches: list[tuple[str, list[str]]] | None = None):
        super().__init__(message)
        self.stage, self.step = stage, step
        self.terms = dict(terms or {})
        self.batches = list(batches or [])


def saturated_share(model: DepthModel, depth: torch.Tensor) -> torch.Tensor:
    """Share (0-d tensor, on the device) of ``depth`` pixels within 0.1 % of the bounds of
    ``model.prediction_range``."""
    lo, hi = model.prediction_range
    depth = depth.detach()
    at_bound = (depth <= lo * (1 + _BOUND_TOLERANCE)) | (depth >= hi * (1 - _BOUND_TOLERANCE))
    return at_bound.float().mean()


@dataclass
class StageLog:
    #: the stage's optimizer steps (all of them, also when this process resumed inside it)
    steps: int = 0
    loss_history: list[tuple[int, dict[str, float]]] = field(default_factory=list)
    #: the step this process started at: 0, or the step of the mid-stage checkpoint it resumed
    start_step: int = 0


#: a label of one checked loss value: (index of the step's batch, or None for a strategy term or
#: the total, name)
_Label = tuple[int | None, str]
_KEYS_SHOWN = 8


class _FiniteGuard:
    """The first step whose loss values were not all finite, and those values, kept on the
    device (``torch.where`` on a stacked tensor: no host sync); read only when a read-out or a
    checkpoint needs it. Steps with another set of labels (a strategy whose terms change) get
    their own slot."""

    def __init__(self) -> None:
        self._slots: dict[tuple[_Label, ...], list[torch.Tensor]] = {}
        #: step -> [(dataset, sample keys)] of its batches, for the steps since the last check
        self._batches: dict[int, list[tuple[str, list[str]]]] = {}

    def record(self, step: int, labels: tuple[_Label, ...], values: list[torch.Tensor],
               batches: list) -> None:
        stacked = torch.stack([v.detach().float().reshape(()) for v in values])
        slot = self._slots.get(labels)
        if slot is None:
            slot = [torch.full((), -1, dtype=torch.long, device=stacked.device),
                    torch.zeros_like(stacked)]
            self._slots[labels] = slot
        newly = (slot[0] < 0) & ~torch.isfinite(stacked).all()
        slot[0] = torch.where(newly, step, slot[0])
        slot[1] = torch.where(newly, stacked, slot[1])
        self._batches[step] = [(b.dataset, list(b.keys)) for b in batches]

    def first_bad(self) -> tuple[int, tuple[_Label, ...], list[float]] | None:
        """``(0-based step, labels, values)`` of the first non-finite step, or ``None`` (one
        host read per slot)."""
        found = None
        for labels, (step_t, values_t) in self._slots.items():
            step = int(step_t)
            if step >= 0 and (found is None or step < found[0]):
                found = (step, labels, values_t.tolist())
        return found

    def forget_batches(self) -> None:
        """Drop the kept batch keys (after a check that found every step finite)."""
        self._batches.clear()

    def error(self, model: DepthModel, ctx: StageContext, n_steps: int,
              interval: tuple[int, int] | None) -> NonFiniteLossError:
        """The error for the first non-finite step (``interval``: the 1-based steps of the log
        read-out that saw it)."""
        where = f"stage {ctx.stage} ({ctx.dataset.name})"
        if interval is not None:
            where += f", steps {interval[0]}-{interval[1]}"
        found = self.first_bad()
        if found is None:  # cannot happen: the total is one of the checked values
            return NonFiniteLossError(f"{where}: the loss is not finite", stage=ctx.stage, step=None)
        step, labels, values = found
        batches = self._batches.get(step, [])
        bad = {(i, name): v for (i, name), v in zip(labels, values) if not math.isfinite(v)}
        parts = []
        for index, (dataset, keys) in enumerate(batches):
            terms = [f"{name} = {v}" for (i, name), v in bad.items() if i == index]
            if not terms:
                continue
            shown = ", ".join(keys[:_KEYS_SHOWN]) + (f" and {len(keys) - _KEYS_SHOWN} more"
                                                     if len(keys) > _KEYS_SHOWN else "")
            origin = "the stage's batch" if index == 0 else "added by the strategy"
            parts.append(f"batch {index + 1} of {len(batches)} ({origin}; dataset {dataset}, "
                         f"samples {shown}): loss term {', '.join(terms)}")
        others = [f"{name} = {v}" for (i, name), v in bad.items() if i is None and name != "total"]
        if others:
            parts.append(f"strategy term {', '.join(others)}")
        if not parts:
            parts.append(f"total = {bad.get((None, 'total'), float('nan'))}")
        named = {(name if i is None else f"{name} (batch {i + 1})"): v for (i, name), v in bad.items()}
        return NonFiniteLossError(
            f"{where}: the loss is not finite, first at step {step + 1} of {n_steps}: "
            f"{'; '.join(parts)}. Model {model.name!r} diverged or the batch holds non-finite "
            "values. The finished stages are kept; try a lower "
            "learning rate or check those samples.",
            stage=ctx.stage, step=step + 1, terms=named, batches=batches,
        )


@dataclass
class LoopState:
    """The training loop's own state between steps: the loss sums of the unfinished log
    interval (device tensors), their step count, whether the collapse warning was given."""

    running: dict[str, torch.Tensor] = field(default_factory=dict)
    since: int = 0
    warned: bool = False

    def state_dict(self, n_steps: int) -> dict[str, Any]:
        """Plain values and CPU tensors (what a mid-stage checkpoint stores as ``in_stage``)."""
        return {"steps": n_steps, "since": self.since, "warned": self.warned,
                "running": {k: v.detach().cpu().clone() if isinstance(v, torch.Tensor)
                            else torch.tensor(v) for k, v in self.running.items()}}

    @classmethod
    def from_state(cls, state: Mapping[str, Any], n_steps: int, device: torch.device) -> "LoopState":
        """The loop state of a mid-stage checkpoint of a stage of ``n_steps`` steps."""
        if int(state.get("steps", n_steps)) != n_steps:
            raise ValueError(f"mid-stage state is for a stage of {state['steps']} steps, this "
                             f"stage has {n_steps}")
        running = {k: v.to(device) for k, v in dict(state.get("running") or {}).items()}
        return cls(running, int(state.get("since", 0)), bool(state.get("warned", False)))


def _step(model: DepthModel, strategy: CLStrategy, ctx: StageContext, batch, optimizer,
          running: dict[str, torch.Tensor], guard: _FiniteGuard | None = None,
          step: int = 0) -> None:
    """One optimizer step; adds its loss terms (on the device) to ``running`` and, with a
    ``guard``, records whether they were all finite (on the device too)."""
    batches = strategy.transform_batches([batch], ctx)
    total = None
    depths = []
    labels: list[_Label] = []
    checked: list[torch.Tensor] = []
    for i, b in enumerate(batches):
        loss, terms, depth = ctx.loss_fn(model, b)
        depths.append(depth)
        total = loss if total is None else total + loss
        for name, value in terms.items():
            running[name] = running.get(name, 0) + value.detach()
            labels.append((i, name))
            checked.append(value)
        labels.append((i, "loss"))
        checked.append(loss)
    running["saturated"] = running.get("saturated", 0) + saturated_share(model, depths[0])
    extra = strategy.loss_terms(batches, depths, ctx)
    for name, value in extra.items():
        total = total + value
        running[name] = running.get(name, 0) + value.detach()
        labels.append((None, name))
        checked.append(value)
    running["total"] = running.get("total", 0) + total.detach()
    if guard is not None:
        guard.record(step, (*labels, (None, "total")), [*checked, total], batches)
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()


def _read_out(model: DepthModel, ctx: StageContext, running: dict[str, torch.Tensor], since: int,
              step: int, warned: bool, guard: _FiniteGuard | None = None,
              n_steps: int = 0) -> tuple[dict[str, float], bool]:
    """The mean loss terms of the last ``since`` steps (the one host sync); raises on a
    non-finite loss (:class:`NonFiniteLossError`, from ``guard`` when given) and warns once
    per stage of a collapse. Returns ``(values, warned)``."""
    values = {k: float(v) / since for k, v in running.items()}
    if not math.isfinite(values["total"]):
        interval = (step + 2 - since, step + 1)
        if guard is not None:
            raise guard.error(model, ctx, n_steps, interval)
        bad = sorted(k for k, v in values.items() if not math.isfinite(v))
        raise NonFiniteLossError(
            f"stage {ctx.stage} ({ctx.dataset.name}), steps {interval[0]}-{interval[1]}: "
            f"the loss is not finite (terms {', '.join(bad)}); model {model.name!r} "
            "diverged. The finished stages are kept; try a lower learning rate.",
            stage=ctx.stage, step=None, terms={k: values[k] for k in bad},
        )
    if guard is not None:
        guard.forget_batches()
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
    *,
    in_stage: Mapping[str, Any] | None = None,
    loss_history: list | None = None,
    on_checkpoint: Callable[[int, dict[str, Any], list], None] | None = None,
) -> StageLog:
    """Run optimizer steps ``start_step..`` of one stage; returns the loss read-outs.

    The stream must stand at ``start_step`` (a fresh stream at 0, or one restored with
    ``BatchStream.load_state_dict``). Resuming inside a stage, ``in_stage`` and ``loss_history``
    are the mid-stage checkpoint's loop state and read-outs (the model, optimizer, strategy and
    RNG already restored by the caller); the returned log then holds the whole stage's read-outs.
    ``should_stop()`` is called after every step and may raise to end the stage there
    (SIGINT/SIGTERM, :mod:`uncle_bench.engine.interrupts`). ``on_checkpoint(step, in_stage,
    loss_history)`` is called after every ``train.checkpoint_every``-th step before the last,
    and before ``should_stop()``'s exception leaves the stage; it is never called with a state
    that holds a non-finite loss (:class:`NonFiniteLossError` is raised instead)."""
    n_steps = total_steps(train, stream.steps_per_epoch)
    if not 0 <= start_step <= n_steps:
        raise ValueError(f"start_step {start_step} is outside the stage's 0..{n_steps} steps")
    if stream.position != start_step:
        raise ValueError(f"the batch stream stands at batch {stream.position}, the stage resumes "
                         f"at step {start_step}")
    log = StageLog(steps=n_steps, loss_history=list(loss_history or []), start_step=start_step)
    loop = LoopState() if in_stage is None else LoopState.from_state(in_stage, n_steps, ctx.device)
    guard = _FiniteGuard()
    every = train.checkpoint_every
    model.train()
    iterator = iter(stream)
    bar = as_progress(progress)(None, desc=f"stage {ctx.stage} {ctx.dataset.name}", total=n_steps,
                                initial=start_step)

    def checkpoint(done: int) -> None:
        if guard.first_bad() is not None:
            raise guard.error(model, ctx, n_steps, None)
        guard.forget_batches()
        on_checkpoint(done, loop.state_dict(n_steps), list(log.loss_history))

    ctx.step = start_step
    for step in range(start_step, n_steps):
        set_lr(optimizer, lr_at_step(train, step, stream.steps_per_epoch))
        _step(model, strategy, ctx, next(iterator).to(ctx.device), optimizer, loop.running,
              guard, step)
        ctx.step = step + 1
        strategy.after_step(ctx)
        loop.since += 1
        bar.update(1)
        if loop.since == train.log_every or step + 1 == n_steps:
            values, loop.warned = _read_out(model, ctx, loop.running, loop.since, step,
                                            loop.warned, guard, n_steps)
            log.loss_history.append((step + 1, values))
            bar.set_postfix(loss=f"{values['total']:.4f}")
            loop.running, loop.since = {}, 0
        last = step + 1 == n_steps
        if on_checkpoint is not None and every and not last and (step + 1) % every == 0:
            checkpoint(step + 1)
        if should_stop is not None:
            try:
                should_stop()
            except BaseException:
                if on_checkpoint is not None and every and not last and (step + 1) % every:
                    checkpoint(step + 1)  # a stop request keeps the steps done so far
                raise
    bar.close()
    return log
