"""The three plugin interfaces of uncle-bench: ``DatasetAdapter``, ``DepthModel``, ``CLStrategy``.

Conventions shared by every interface (the harness relies on them):

* Images are float32 tensors in **[0, 1]**, shape ``(3, H, W)`` per sample, ``(N, 3, H, W)``
  batched. (The official code feeds [0, 255] and divides inside each model; a model that
  imports official weights therefore skips that division.)
* Depth maps (sparse, ground truth, predictions) are float32 in **metres**, shape ``(1, H, W)``
  per sample; ``0`` means "no measurement".
* The validity map is ``(sparse_depth > 0)`` as float32, shape ``(1, H, W)``.
* Intrinsics ``K`` are float32 ``(3, 3)`` per sample, ``(N, 3, 3)`` batched, in pixels of the
  tensor they travel with (a crop shifts the principal point; a resize scales the row).
* A relative pose ``g_{tau t}`` is a float32 ``(N, 4, 4)`` rigid transform that maps points in the
  camera frame of ``I_t`` into the camera frame of ``I_tau``.
"""

from __future__ import annotations

import abc
import types
import typing
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Iterator, Literal, Mapping, Sequence

import torch
from pydantic import BaseModel, ConfigDict
from torch import nn

Setting = Literal["indoor", "outdoor"]

__all__ = [
    "Setting",
    "EvalProtocol",
    "TrainSample",
    "EvalSample",
    "Batch",
    "DatasetAdapter",
    "DepthModel",
    "StageContext",
    "CLStrategy",
    "StrategyParams",
    "collate",
]


# --------------------------------------------------------------------------------------------
# Samples and batches
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalProtocol:
    """How a dataset is scored.

    ``min_depth``/``max_depth`` (metres): ground-truth pixels are kept when
    ``min_depth < gt < max_depth`` (strict, as the official ``validate``).
    ``crop``: ``(height, width)`` of a bottom-centre crop applied to prediction and ground truth
    before masking, or ``None``. When the image is smaller than the crop along an axis, the whole
    axis is kept (the official code wraps a negative index there; we do not).
    """

    min_depth: float
    max_depth: float
    crop: tuple[int, int] | None = None


@dataclass
class TrainSample:
    """One training triplet. ``image`` is I_t; ``prev``/``next`` are I_{t-1}/I_{t+1}.

    ``key`` identifies the sample inside its dataset (a stable string: a replay buffer stores keys,
    not pixels). ``dataset`` is the registered dataset name. ``pose_prev``/``pose_next`` are the
    relative poses g_{t-1,t}, g_{t+1,t} ``(4, 4)`` when the dataset knows them (odometry, or the
    synthetic twins' exact camera path), else ``None``; they are used only with
    ``train.pose = "dataset"`` (the paper: "g is given or estimated by a pose network").
    """

    image: torch.Tensor  # (3, H, W) in [0, 1]
    prev: torch.Tensor  # (3, H, W)
    next: torch.Tensor  # (3, H, W)
    sparse_depth: torch.Tensor  # (1, H, W) metres, 0 = none
    intrinsics: torch.Tensor  # (3, 3)
    key: str = ""
    dataset: str = ""
    pose_prev: torch.Tensor | None = None  # (4, 4)
    pose_next: torch.Tensor | None = None  # (4, 4)

    @property
    def validity(self) -> torch.Tensor:
        return (self.sparse_depth > 0).to(self.sparse_depth.dtype)


@dataclass
class EvalSample:
    """One evaluation frame with ground truth (``(1, H, W)`` metres, 0 = invalid)."""

    image: torch.Tensor
    sparse_depth: torch.Tensor
    intrinsics: torch.Tensor
    ground_truth: torch.Tensor
    key: str = ""
    dataset: str = ""

    @property
    def validity(self) -> torch.Tensor:
        return (self.sparse_depth > 0).to(self.sparse_depth.dtype)


@dataclass
class Batch:
    """A batch of training triplets from **one** dataset (so one image size).

    A training step works on a list of ``Batch`` (a strategy such as Replay adds batches from
    other datasets, which may have other sizes); their losses are summed.
    """

    image: torch.Tensor  # (N, 3, H, W)
    prev: torch.Tensor  # (N, 3, H, W)
    next: torch.Tensor  # (N, 3, H, W)
    sparse_depth: torch.Tensor  # (N, 1, H, W)
    validity: torch.Tensor  # (N, 1, H, W)
    intrinsics: torch.Tensor  # (N, 3, 3)
    keys: list[str] = field(default_factory=list)
    dataset: str = ""
    pose_prev: torch.Tensor | None = None  # (N, 4, 4), when every sample has one
    pose_next: torch.Tensor | None = None  # (N, 4, 4)

    def to(self, device: torch.device | str) -> "Batch":
        names = ("image", "prev", "next", "sparse_depth", "validity", "intrinsics", "pose_prev", "pose_next")
        move = {
            name: getattr(self, name).to(device, non_blocking=True)
            for name in names
            if getattr(self, name) is not None
        }
        return replace(self, **move)

    def __len__(self) -> int:
        return int(self.image.shape[0])


def collate(samples: Sequence[TrainSample]) -> Batch:
    """Stack training samples of one dataset (same size) into a :class:`Batch`."""
    if not samples:
        raise ValueError("collate() needs at least one sample")
    sparse = torch.stack([s.sparse_depth for s in samples])
    has_pose = all(s.pose_prev is not None and s.pose_next is not None for s in samples)
    return Batch(
        image=torch.stack([s.image for s in samples]),
        prev=torch.stack([s.prev for s in samples]),
        next=torch.stack([s.next for s in samples]),
        sparse_depth=sparse,
        validity=(sparse > 0).to(sparse.dtype),
        intrinsics=torch.stack([s.intrinsics for s in samples]),
        keys=[s.key for s in samples],
        dataset=samples[0].dataset,
        pose_prev=torch.stack([s.pose_prev for s in samples]) if has_pose else None,
        pose_next=torch.stack([s.pose_next for s in samples]) if has_pose else None,
    )


# --------------------------------------------------------------------------------------------
# Datasets
# --------------------------------------------------------------------------------------------


class DatasetAdapter(abc.ABC):
    """A dataset: training triplets, evaluation frames with ground truth, and its protocol.

    Class attributes a subclass sets:

    * ``name``: the registered name (``synthetic-kitti``, ``kitti``, ...).
    * ``setting``: ``"indoor"`` or ``"outdoor"``; models pick their configuration (prediction
      range, pooling sizes) from it, never from a substring of a name.
    * ``protocol``: the :class:`EvalProtocol`.
    * ``train_crop``: the default training crop ``(height, width)`` or ``None``.

    An adapter is built with ``root`` (where its files are or go) and ``options`` (a mapping of
    adapter-specific settings, e.g. the number of synthetic frames); ``prepare()`` is called once
    before use and may generate or index files. Sample access is by index and must be
    deterministic: the same index gives the same tensors (augmentation is the harness's job).
    """

    name: ClassVar[str]
    setting: ClassVar[Setting]
    protocol: ClassVar[EvalProtocol]
    #: (height, width) of the random training crop the official scripts use, or None (full frame)
    train_crop: ClassVar[tuple[int, int] | None] = None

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

    def iter_eval(self) -> Iterator[EvalSample]:
        for i in range(self.num_eval()):
            yield self.eval_sample(i)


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
    def prediction_range(self) -> tuple[float, float]:
        """``(lowest, highest)`` depth (metres) the output can take; default ``(min_depth,
        max_depth)``. Training reports the share of predicted pixels at these bounds
        (``saturated`` in the loss history): a saturated output usually has no gradient."""
        return self.min_depth, self.max_depth

    def forward(self, image, sparse_depth, validity, intrinsics):  # noqa: D401 - nn.Module API
        return self.forward_depth(image, sparse_depth, validity, intrinsics)

    def extra_losses(self, batch: Batch, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        """Model-specific loss terms (already weighted), e.g. a pose-consistency term. Default: none."""
        return {}

    def depth_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.depth_net.parameters() if p.requires_grad]

    def pose_parameters(self) -> list[nn.Parameter]:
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
        from uncle_bench.io import atomic_torch_save

        atomic_torch_save(
            {
                "model": self.name,
                "setting": self.setting,
                "state_dict": self.state_dict(),
                "extra": dict(extra or {}),
            },
            path,
        )

    def restore(self, path: str) -> dict[str, Any]:
        """Load a file written by :meth:`save`, or a runner's stage checkpoint (``stage-K.pt``)."""
        payload = torch.load(path, map_location="cpu", weights_only=False)
        if isinstance(payload, dict) and "model_name" in payload and "model" in payload:
            payload = {  # a stage checkpoint of the runner
                "model": payload["model_name"],
                "setting": payload.get("setting"),
                "state_dict": payload["model"],
                "extra": {"stage": payload.get("stage"), "stage_key": payload.get("stage_key")},
            }
        if not isinstance(payload, dict) or "state_dict" not in payload:
            raise ValueError(f"{path}: not an uncle-bench checkpoint (no 'state_dict' key)")
        if payload.get("model") != self.name or payload.get("setting") != self.setting:
            raise ValueError(
                f"{path}: checkpoint is for model {payload.get('model')!r} "
                f"({payload.get('setting')}), expected {self.name!r} ({self.setting})"
            )
        self.load_state_dict(payload["state_dict"])
        return payload.get("extra", {})


# --------------------------------------------------------------------------------------------
# Continual-learning strategies
# --------------------------------------------------------------------------------------------


def _type_name(annotation: Any) -> str:
    """``int``, ``int | None``, ``'add' | 'split'`` (a ``Literal`` lists its choices)."""
    if typing.get_origin(annotation) is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if annotation is type(None):
        return "None"
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


class StrategyParams(BaseModel):
    """Base class of a strategy's hyper-parameters (unknown keys are rejected)."""

    model_config = ConfigDict(extra="forbid")

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One ``{"name", "type", "default", "description"}`` per hyper-parameter, in declaration
        order (what ``uncle-bench info strategy NAME`` prints)."""
        out = []
        for name, info in cls.model_fields.items():
            type_name = _type_name(info.annotation)
            default = None if info.is_required() else info.get_default(call_default_factory=True)
            out.append(
                {
                    "name": name,
                    "type": type_name,
                    "default": default,
                    "required": info.is_required(),
                    "description": info.description or "",
                }
            )
        return out


@dataclass
class StageContext:
    """What the runner hands a strategy at each call.

    ``stage`` is 1-based; ``dataset`` the adapter trained on in this stage; ``previous`` the
    adapters of stages 1..stage-1 in order. ``loss_fn(model, batch) -> (total, terms)`` computes the
    unsupervised loss of a model on a batch (so a strategy can train an auxiliary network or compute
    a Fisher). ``make_optimizer(params)`` builds an optimizer with the run's settings.
    ``seed`` is the run seed; ``device`` the torch device; ``config`` the run configuration;
    ``progress(iterable, desc, total)`` wraps a loop in the run's progress display.
    """

    stage: int
    model: DepthModel
    dataset: DatasetAdapter
    previous: list[DatasetAdapter]
    device: torch.device
    seed: int
    batch_size: int
    loss_fn: Any
    make_optimizer: Any
    make_batch: Any  # make_batch(adapter, indices) -> Batch on device
    config: Any = None
    progress: Any = None
    step: int = 0  # optimizer steps done in this stage
    num_stages: int = 0  # stages in the sequence (a strategy may skip work after the last)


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

    def __init__(self, params: StrategyParams | Mapping[str, Any] | None = None):
        if params is None or isinstance(params, Mapping):
            params = self.Params(**dict(params or {}))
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
        """Called after each optimizer step (ANCL steps its auxiliary network here)."""

    def after_stage(self, ctx: StageContext) -> None:
        """Called after the last step of a stage (EWC computes its Fisher, Replay fills its buffer)."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state:
            raise ValueError(f"strategy {self.name!r} keeps no state but was given {sorted(state)}")
