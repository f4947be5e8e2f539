"""The three plugin interfaces of uncle-bench: ``DatasetAdapter``, ``DepthModel``, ``CLStrategy``,
and the ``StageContext`` the runner hands a strategy.

The data they exchange (samples, batches, the evaluation protocol) and its conventions (images
in [0, 1], depths in metres, ``(N, C, H, W)``) are in :mod:`uncle_bench.core.samples`.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterable, Iterator, Mapping, Protocol

import torch
from torch import nn

from uncle_bench.core.checkpoint import read_model_file, save_model_file
from uncle_bench.core.options import Options
from uncle_bench.core.samples import Batch, EvalProtocol, EvalSample, Setting, TrainSample

__all__ = [
    "DatasetAdapter",
    "DatasetOptions",
    "DepthModel",
    "StageContext",
    "CLStrategy",
    "StrategyParams",
    "LossFn",
    "no_progress",
    "as_progress",
    "resolve_crop",
    "Progress",
]


# --------------------------------------------------------------------------------------------
# Datasets
# --------------------------------------------------------------------------------------------


class DatasetOptions(Options):
    """Options of an adapter that declares none: any key is accepted unvalidated (adapters written
    before options were declared keep working). Declare your own subclass of
    :class:`~uncle_bench.core.options.Options` as ``Options`` to get validation and
    ``uncle-bench info dataset NAME``."""

    model_config = {"extra": "allow"}


class DatasetAdapter(abc.ABC):
    """A dataset: training triplets, evaluation frames with ground truth, and its protocol.

    Class attributes a subclass sets:

    * ``name``: the registered name (``synthetic-kitti``, ``kitti``, ...).
    * ``setting``: ``"indoor"`` or ``"outdoor"``; models pick their configuration (prediction
      range, pooling sizes) from it, never from a substring of a name.
    * ``protocol``: the :class:`EvalProtocol`.
    * ``train_crop``: the default training crop ``(height, width)`` or ``None``.

    An adapter is built with ``root`` (where its files are or go) and ``options`` (a mapping of
    adapter-specific settings, e.g. the number of synthetic frames). ``Options`` is the pydantic
    model of those settings: the runner validates ``data.datasets.NAME.options`` against it
    before building the adapter, and ``uncle-bench info dataset NAME`` lists it. The adapter still
    receives the mapping as given (``self.options``). ``prepare()`` is called once
    before use and may generate or index files. Sample access is by index and must be
    deterministic: the same index gives the same tensors (augmentation is the harness's job).

    Optional method: ``train_ground_truth(index) -> Tensor (1, H, W)``, metres, 0 = none: the
    ground truth of training triplet ``index``'s frame t. ``eval.validation`` (a validation split
    held out of the training samples, :mod:`uncle_bench.engine.validation`) and ScaffNet's
    pre-training use it; without it validation is refused with an error naming the dataset.
    """

    name: ClassVar[str]
    setting: ClassVar[Setting]
    protocol: ClassVar[EvalProtocol]
    #: (height, width) of the random training crop the official scripts use, or None (full frame)
    train_crop: ClassVar[tuple[int, int] | None] = None
    #: the pydantic model of ``options`` (default: anything, unvalidated)
    Options: ClassVar[type[Options]] = DatasetOptions

    def __init__(self, root: str | None = None, options: Mapping[str, Any] | None = None):
        self.root = root
        self.options = dict(options or {})

    def prepare(self) -> None:
        """Index, verify or generate the files. Raise with the missing path named on failure."""

    @abc.abstractmethod
    def num_train(self) -> int:
        """Number of training triplets."""

    @abc.abstractmethod
    def train_sample(self, index: int) -> TrainSample:
        """Training triplet ``index`` (0 <= index < num_train())."""

    @abc.abstractmethod
    def num_eval(self) -> int:
        """Number of evaluation frames."""

    @abc.abstractmethod
    def eval_sample(self, index: int) -> EvalSample:
        """Evaluation frame ``index`` with ground truth."""

    def fingerprint(self) -> dict[str, Any]:
        """What identifies this dataset's content (for provenance and stage hashes)."""
        return {"name": self.name, "root": self.root, "options": self.options}

    def prepare_dataset(self, *, force: bool = False, echo: Callable[[str], None] | None = None
                        ) -> dict[str, Any]:
        """Scan the dataset once and write what later runs need (``uncle-bench prepare``); returns
        a summary (at least ``num_train`` and ``num_eval``). ``force`` scans again even when a
        prepared copy exists. Default: ``prepare()``."""
        self.prepare()
        return {"num_train": self.num_train(), "num_eval": self.num_eval()}

    def verify(self) -> list[str]:
        """Re-check the dataset's files (``uncle-bench verify``): one line per problem, empty when
        all is well. Default: ``prepare()``, then read the first and last sample of each split."""
        problems = []
        try:
            self.prepare()
            for n, get in ((self.num_train(), self.train_sample), (self.num_eval(), self.eval_sample)):
                for i in sorted({0, n - 1}) if n else ():
                    get(i)
        except Exception as exc:  # noqa: BLE001 - reported, not raised
            problems.append(f"{type(exc).__name__}: {exc}")
        return problems

    def inspect_sample(self, split: str, index: int) -> dict[str, Any]:
        """One sample as numpy arrays, before augmentation (``uncle-bench inspect``): ``image``
        (H, W, 3) uint8, ``image_prev``/``image_next`` (training), ``sparse_depth`` and
        ``ground_truth`` (H, W) float32 metres (0 = none), ``validity`` (H, W) uint8,
        ``intrinsics`` (3, 3) float32 and ``key``. ``split`` is ``train`` or ``test``."""
        import numpy as np

        def rgb(t: torch.Tensor) -> Any:
            return (t.permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).numpy()

        if split not in ("train", "test"):
            raise ValueError(f"split must be train or test, got {split!r}")
        self.prepare()
        s = self.train_sample(index) if split == "train" else self.eval_sample(index)
        out = {"image": rgb(s.image), "sparse_depth": s.sparse_depth[0].numpy().astype(np.float32),
               "validity": (s.sparse_depth[0] > 0).numpy().astype(np.uint8),
               "intrinsics": s.intrinsics.numpy().astype(np.float32), "key": np.array(s.key)}
        if split == "train":
            out["image_prev"], out["image_next"] = rgb(s.prev), rgb(s.next)
        else:
            out["ground_truth"] = s.ground_truth[0].numpy().astype(np.float32)
        return out

    def iter_eval(self) -> Iterator[EvalSample]:
        """The evaluation frames in index order (:meth:`eval_sample` of ``0..num_eval()-1``)."""
        for i in range(self.num_eval()):
            yield self.eval_sample(i)


def resolve_crop(adapter: DatasetAdapter, setting: tuple[int, int] | str) -> tuple[int, int] | None:
    """The training crop for ``adapter`` under ``train.crop``: ``"none"`` (full frames),
    ``"dataset"`` (the adapter's ``train_crop``) or an explicit ``(height, width)``."""
    if setting == "none":
        return None
    if setting == "dataset":
        return adapter.train_crop
    return tuple(setting)  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------


class DepthModel(nn.Module, abc.ABC):
    """A depth-completion network f(I, z, K) -> dense depth, with the pose network it trains with.

    Subclasses set ``name`` and implement :meth:`forward_depth` and :meth:`forward_pose`;
    ``depth_parameters()`` (what continual-learning regularisers act on) and
    ``pose_parameters()`` default to the parameters of ``self.depth_net`` / ``self.pose_net``.
    ``setting`` is fixed at construction (``"indoor"`` or ``"outdoor"``); ``min_depth`` and
    ``max_depth`` (metres) bound its predictions.

    Save/restore is ``state_dict()``/``load_state_dict()`` (both networks); ``save()``/``restore()``
    write/read a file atomically with the model name and setting so a mismatch is reported.
    """

    name: ClassVar[str]
    #: the pydantic model of a factory's ``model.options`` (a factory function may carry its own
    #: ``Options`` attribute instead; default: anything, unvalidated)
    Options: ClassVar[type[Options] | None] = None
    #: False when forward_depth leaves torch (e.g. a scipy scaffold), so torch.func transforms
    #: such as vmap cannot trace it; strategies then use per-sample loops.
    supports_vmap: ClassVar[bool] = True

    def __init__(self, setting: Setting, min_depth: float, max_depth: float):
        super().__init__()
        self.setting = setting
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)

    @abc.abstractmethod
    def forward_depth(
        self,
        image: torch.Tensor,
        sparse_depth: torch.Tensor,
        validity: torch.Tensor,
        intrinsics: torch.Tensor,
    ) -> torch.Tensor:
        """Dense depth ``(N, 1, H, W)`` in metres from ``image (N,3,H,W)`` in [0,1],
        ``sparse_depth``/``validity`` ``(N,1,H,W)`` and ``intrinsics (N,3,3)``."""

    @abc.abstractmethod
    def forward_pose(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        """Relative pose ``g_{tau t}`` ``(N, 4, 4)`` mapping camera-t points into camera tau."""

    @property
    def fast_loss_kernels(self) -> bool:
        """Whether :func:`~uncle_bench.ops.losses.unsupervised_loss` may compute this model's
        shared terms with their fast kernels (today the SSIM's 3 x 3 means as separable box sums,
        equal to ``avg_pool2d`` to float32 rounding, :mod:`uncle_bench.ops.box_filter`) in the
        current mode. Default ``False``. Return ``True`` only where the choice is part of a
        result's identity (the paper models: their ``paths`` option, training on the fast path),
        since it changes float rounding and so the numbers."""
        return False

    @property
    def prediction_range(self) -> tuple[float, float]:
        """``(lowest, highest)`` depth (metres) the output can take; default ``(min_depth,
        max_depth)``. Training reports the share of predicted pixels at these bounds
        (``saturated`` in the loss history): a saturated output usually has no gradient."""
        return self.min_depth, self.max_depth

    def forward(self, image, sparse_depth, validity, intrinsics):  # noqa: D401 - nn.Module API
        """``model(image, sparse_depth, validity, intrinsics)`` is :meth:`forward_depth`."""
        return self.forward_depth(image, sparse_depth, validity, intrinsics)

    def extra_losses(self, batch: Batch, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        """Model-specific loss terms (already weighted), e.g. a pose-consistency term. Default: none."""
        return {}

    def depth_parameters(self) -> list[nn.Parameter]:
        """The trainable parameters of the depth network (default: ``self.depth_net``'s with
        ``requires_grad``): what parameter regularisers (EWC, ANCL) act on, and what
        :func:`~uncle_bench.core.params.named_depth_parameters` keys by name. Override it when the
        depth network is not one ``depth_net`` module; frozen parts stay out."""
        return [p for p in self.depth_net.parameters() if p.requires_grad]

    def pose_parameters(self) -> list[nn.Parameter]:
        """The trainable parameters of the pose network (default: ``self.pose_net``'s with
        ``requires_grad``); trained with the depth network, it is not what the built-in strategies
        regularise."""
        return [p for p in self.pose_net.parameters() if p.requires_grad]

    def describe(self) -> dict[str, Any]:
        """Configuration and parameter counts, for ``uncle-bench info`` and provenance."""
        frozen = sum(p.numel() for p in self.parameters() if not p.requires_grad)
        return {
            "name": self.name,
            "setting": self.setting,
            "min_depth": self.min_depth,
            "max_depth": self.max_depth,
            "depth_parameters": sum(p.numel() for p in self.depth_parameters()),
            "pose_parameters": sum(p.numel() for p in self.pose_parameters()),
            "frozen_parameters": frozen,
        }

    def save(self, path: str, extra: Mapping[str, Any] | None = None) -> None:
        """Write the weights atomically with the model name and setting
        (:func:`uncle_bench.core.checkpoint.save_model_file`)."""
        save_model_file(self, path, extra)

    def restore(self, path: str) -> dict[str, Any]:
        """Load a file written by :meth:`save`, or a runner's stage checkpoint (``stage-K.pt``);
        returns its ``extra`` mapping (:func:`uncle_bench.core.checkpoint.read_model_file`)."""
        weights = read_model_file(path, expect_model=self.name, expect_setting=self.setting)
        self.load_state_dict(weights.state_dict)
        return weights.extra


# --------------------------------------------------------------------------------------------
# Continual-learning strategies
# --------------------------------------------------------------------------------------------


class StrategyParams(Options):
    """Base class of a strategy's hyper-parameters (unknown keys are rejected); an
    :class:`~uncle_bench.core.options.Options` like model and dataset options."""


class LossFn(Protocol):
    """``loss_fn(model, batch) -> (total, terms, depth)``: the run's unsupervised loss of ``model``
    on ``batch`` (a 0-d tensor, the named weighted terms, and the predicted depth)."""

    def __call__(
        self, model: DepthModel, batch: Batch
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]: ...


class Progress(Protocol):
    """``progress(iterable=None, desc="", total=None, **kw)``: wraps a loop in the run's progress
    display and returns an iterable (with ``iterable=None``, a bar with ``update``/``close``)."""

    def __call__(
        self, iterable: Iterable | None = None, desc: str = "", total: int | None = None, **kw: Any
    ) -> Any: ...


class _NullBar:
    """What :func:`no_progress` returns: iterates ``iterable`` and ignores bar calls."""

    def __init__(self, iterable: Iterable | None):
        self._iterable = iterable if iterable is not None else ()

    def __iter__(self) -> Iterator:
        return iter(self._iterable)

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def no_progress(iterable: Iterable | None = None, desc: str = "", total: int | None = None,
                **kw: Any) -> Any:
    """A :class:`Progress` that shows nothing."""
    return _NullBar(iterable)


def as_progress(factory: Callable[..., Any] | None) -> Progress:
    """A :class:`Progress` that accepts ``(iterable, desc, total)`` positionally or by name, from
    any keyword-style factory (``tqdm``-like) or ``None`` (no display)."""
    if factory is None:
        return no_progress
    if getattr(factory, "_uncle_bench_progress", False):
        return factory

    def progress(iterable: Iterable | None = None, desc: str = "", total: int | None = None,
                 **kw: Any) -> Any:
        return factory(iterable, desc=desc, total=total, **kw)

    progress._uncle_bench_progress = True  # type: ignore[attr-defined]
    return progress


def _no_crop(adapter: DatasetAdapter) -> None:
    return None


@dataclass
class StageContext:
    """What the runner hands a strategy at each call.

    * ``stage`` is 1-based, ``num_stages`` the stages in the sequence; ``step`` the optimizer
      steps done in this stage.
    * ``model`` the model being trained; ``dataset`` the adapter of this stage; ``previous`` the
      adapters of stages 1..stage-1 in order.
    * ``device``, ``seed`` (the run seed), ``batch_size`` (``train.batch_size``).
    * ``loss_fn(model, batch) -> (total, terms, depth)``: the run's unsupervised loss (so a
      strategy can train an auxiliary network or compute a Fisher).
    * ``make_optimizer(params)``: an Adam optimizer over ``params`` at the run's first learning
      rate (the run's optimizer builder).
    * ``make_batch(adapter, indices) -> Batch``: full-frame training samples, on ``device``.
    * ``lr_at(step) -> float``: the run's learning rate at 0-based step ``step`` of this stage.
    * ``train_crop(adapter) -> (h, w) | None``: the crop the run's training stream uses.
    * ``progress(iterable, desc, total)``: wraps a loop in the run's progress display (always
      callable; shows nothing when the run has no display).
    * ``config``: the run configuration (read-only; prefer the typed fields above).
    """

    stage: int
    model: DepthModel
    dataset: DatasetAdapter
    previous: list[DatasetAdapter]
    device: torch.device
    seed: int
    batch_size: int
    loss_fn: LossFn
    make_optimizer: Callable[[Iterable[nn.Parameter]], torch.optim.Optimizer]
    make_batch: Callable[[DatasetAdapter, Iterable[int]], Batch]
    config: Any = None
    progress: Progress = no_progress
    step: int = 0
    num_stages: int = 0
    lr_at: Callable[[int], float] | None = None
    train_crop: Callable[[DatasetAdapter], tuple[int, int] | None] = _no_crop

    def __post_init__(self) -> None:
        self.progress = as_progress(self.progress)
        train = getattr(self.config, "train", None)
        if train is None:
            return
        # a context built by hand with only a run configuration gets the typed callables from it
        if self.lr_at is None:
            self.lr_at = lambda step: train.lr_at_step(
                step, max(1, self.dataset.num_train() // self.batch_size)
            )
        if self.train_crop is _no_crop:
            self.train_crop = lambda adapter: resolve_crop(adapter, train.crop)


class CLStrategy(abc.ABC):
    """A continual-learning method: the runner calls these hooks in this order per stage::

        before_stage(ctx)
        for each step:  batches = transform_batches([batch], ctx)
                        loss = sum(unsupervised loss of each batch) + sum(loss_terms(...).values())
                        backward; optimizer step; after_step(ctx)
        after_stage(ctx)

    ``Params`` is the pydantic model of its hyper-parameters; ``self.params`` holds the values.
    ``state_dict()`` returns everything a resumed run needs (tensors allowed; it is saved with
    ``torch.save``) and ``load_state_dict()`` restores it.
    """

    name: ClassVar[str]
    Params: ClassVar[type[StrategyParams]] = StrategyParams
    #: ``True`` for a method that uses the identity of the dataset at test time (e.g. one head or
    #: adapter per dataset, chosen by the evaluated dataset's name): the leaderboard ranks such
    #: runs on a separate "dataset-identity track", never together with the others.
    uses_dataset_identity: ClassVar[bool] = False
    #: The first stage whose *training* this strategy's hooks can change (``None``: none, the
    #: strategy trains exactly like Finetuned). Stage k's training is what the model, pose net,
    #: optimizer, RNG, batch stream and loss log are after its last step, before
    #: ``after_stage``. Stages before it are trained as Finetuned trains them, so the shared-stage
    #: cache may reuse them across strategies (:mod:`uncle_bench.engine.cache`): such a stage's
    #: ``before_stage`` and ``after_stage`` still run, its steps do not. Declare 2 only if
    #: ``before_stage``, ``transform_batches``, ``loss_terms`` and ``after_step`` of stage 1
    #: leave the model, the optimizer, the global RNG and the logged loss terms as Finetuned's
    #: (return ``{}`` from ``loss_terms``, not a zero term) and keep no state from those steps
    #: that ``after_stage`` or later stages read. The default, 1, is always safe: every stage is
    #: this strategy's own. A strategy that overrides one of those four hooks gets its stages
    #: from the cache only before :attr:`first_observed_stage` as well.
    #: ``check_strategy`` (``uncle_bench.api.testing``, check (f)) fails a declaration that a
    #: run given Finetuned's training of those stages contradicts.
    first_changed_stage: ClassVar[int | None] = 1
    #: The first stage whose steps this strategy's step hooks (``before_stage``,
    #: ``transform_batches``, ``loss_terms``, ``after_step``) may observe or act on (``None``:
    #: none). The engine reads it only for a strategy that overrides one of those hooks: a stage
    #: before both this and :attr:`first_changed_stage` is taken from the shared-stage cache,
    #: any other stage is keyed with the strategy and trained for it. Declare 2 only if those
    #: hooks are no-ops in stage 1 (the batches unchanged, no loss term, no state kept from the
    #: steps), as the built-ins' are; ``check_strategy`` verifies it (check (f)). The
    #: declaration covers the hooks of the class that sets it and of its bases: a subclass that
    #: overrides a step hook again (or an instance that sets one) observes the steps from stage 1
    #: until it declares this itself. The default, 1, is always safe.
    first_observed_stage: ClassVar[int | None] = 1

    def changes_training(self, stage: int) -> bool:
        """Whether this strategy (with its ``params``) can make stage ``stage``'s training differ
        from Finetuned's; default: from :attr:`first_changed_stage` on. The shared-stage cache
        also keys a stage with the strategy when the strategy may observe its steps
        (:attr:`first_observed_stage`), whatever this returns."""
        first = self.first_changed_stage
        return first is not None and stage >= first

    def __init__(self, params: StrategyParams | Mapping[str, Any] | None = None):
        if params is None or isinstance(params, Mapping):
            from uncle_bench.core.options import parse_options

            name = getattr(self, "name", type(self).__name__)
            params = parse_options(self.Params, params, kind="strategy", name=name,
                                   field="strategy.params")
        self.params = params

    def before_stage(self, ctx: StageContext) -> None:
        """Called before the first step of stage ``ctx.stage`` (model already loaded)."""

    def transform_batches(self, batches: list[Batch], ctx: StageContext) -> list[Batch]:
        """Change or extend the step's batches (Replay adds buffer batches). Default: unchanged."""
        return batches

    def loss_terms(
        self, batches: list[Batch], depths: list[torch.Tensor], ctx: StageContext
    ) -> dict[str, torch.Tensor]:
        """Named, already-weighted loss terms added to the unsupervised loss. ``depths[i]`` is the
        model's prediction for ``batches[i]``. Default: none."""
        return {}

    def after_step(self, ctx: StageContext) -> None:
        """Called after each optimizer step (ANCL steps its auxiliary network here). The
        parameters are already updated; each ``p.grad`` still holds the gradient of the step's
        total loss (the unsupervised terms plus :meth:`loss_terms`), cleared only before the next
        backward; ``ctx.step`` is the number of steps done in the stage."""

    def after_stage(self, ctx: StageContext) -> None:
        """Called after the last step of a stage (EWC computes its Fisher, Replay fills its buffer)."""

    def state_dict(self) -> dict[str, Any]:
        """Everything the strategy keeps between calls (EWC's Fisher and anchor, a replay buffer,
        a frozen teacher, counters), as plain containers of tensors and numbers: the stage and
        mid-stage checkpoints save it and :meth:`load_state_dict` gets it back on resume, so a
        resumed run continues exactly. Default: ``{}`` (no state)."""
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned. On a resume at a stage boundary it is called
        before the next ``before_stage``; on a resume inside a stage, after that stage's
        ``before_stage`` (so it overwrites what ``before_stage`` set up). Default: refuse any
        state, naming its keys."""
        if state:
            raise ValueError(f"strategy {self.name!r} keeps no state but was given {sorted(state)}")
