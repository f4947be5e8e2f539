"""Import checkpoints written by the official code (alexklwong/continual-depth-completion and
alexklwong/calibrated-backprojection-network) into the uncle-bench models, and export them back.

This module is the generic machinery; it knows no model. Each network owns the rules that name
its tensors the official way, next to its definition (as timm model files carry their
``checkpoint_filter_fn``), and each importable model declares its official file layout as the
class attribute ``official_layout`` (an :class:`OfficialLayout`) of its ``DepthModel`` class:

====================  ========================================================================
mapping               where
====================  ========================================================================
VGG encoders          :data:`.vgg.VGG_OFFICIAL_RULES`
decoders              :data:`.decoders.VOICED_DECODER_OFFICIAL_RULES`,
                      :data:`.decoders.MULTISCALE_DECODER_OFFICIAL_RULES`
ScaffNet              :data:`.scaffnet.SPP_OFFICIAL_RULES`,
                      :data:`.scaffnet.SCAFFNET_OFFICIAL_PARTS` (its three dicts)
KBNet                 :data:`.kbnet.SPARSE_TO_DENSE_POOL_OFFICIAL_RULES`,
                      :data:`.kbnet.KBNET_ENCODER_OFFICIAL_RULES`
``posenet`` pose net  :data:`.posenet.POSENET_OFFICIAL_PARTS`
ResNet-18 pose net    :data:`.posenet_resnet.RESNET_POSE_OFFICIAL_PARTS`
file layouts          ``VOICEDModel``, ``FusionNetModel``, ``KBNetModel``: ``.official_layout``
====================  ========================================================================

Official files are ``torch.save`` dicts, one per network (depth and pose are separate files):
``train_step``, an optimizer state and one ``<module>_state_dict`` per sub-network.

Rules (:class:`Rule`) map OUR tensor names to the OFFICIAL ones; one direction is enough, since
both loading and exporting enumerate our module's state dict. The first rule whose pattern matches
wins; then, because every official ``Conv2d`` wrapper holds ``conv`` and ``batch_norm`` where ours
(:class:`.layers.ConvBlock`) hold ``conv`` and ``bn``, a ``.bn.`` segment becomes ``.batch_norm.``.

Loading checks every tensor: the first one that is missing, mis-shaped or unexpected raises
:class:`OfficialCheckpointError` naming the file, the dict key and the official tensor name (a
layout's ``shape_hint`` may add a likely cause, e.g. KBNet's pool count for the other setting). A
``module.`` prefix (``DataParallel``) is stripped. Images: the official models divide [0, 255]
images by 255 internally; ours take [0, 1] images, so an imported model computes the same
function on ``image / 255``.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import torch
from torch import nn

from uncle_bench.api import DepthModel, UnknownNameError, get_registry

__all__ = [
    "OfficialCheckpointError",
    "Rule",
    "official_name",
    "official_state_dict",
    "OfficialPart",
    "OfficialLayout",
    "ShapeHint",
    "submodule",
    "official_layout",
    "load_official_module",
    "load_official_parts",
    "read_official_file",
    "import_official_checkpoint",
    "export_official_checkpoint",
]


class OfficialCheckpointError(ValueError):
    """An official checkpoint does not fit the model (first bad tensor named)."""


# ------------------------------------------------------------------------------------------------
# the rule engine
# ------------------------------------------------------------------------------------------------


class Rule(NamedTuple):
    """``(pattern, replacement)``: a regex on OUR tensor name and the OFFICIAL name, as an
    ``re`` template (``r"conv\\1.\\2"``) or a function of the match."""

    pattern: str
    replacement: str | Callable[[re.Match[str]], str]


def _batch_norm_name(name: str) -> str:
    """Our ``ConvBlock``'s ``.bn.`` -> the official wrapper's ``.batch_norm.`` (applied last)."""
    return re.sub(r"(^|\.)bn\.", r"\1batch_norm.", name)


def official_name(rules: Sequence[Rule], ours: str) -> str:
    """The official name of our tensor ``ours`` under ``rules`` (the first matching rule)."""
    for pattern, replacement in rules:
        m = re.match(pattern, ours)
        if m:
            name = replacement(m) if callable(replacement) else m.expand(replacement)
            return _batch_norm_name(name)
    raise KeyError(f"no official name rule for tensor {ours!r}")


def official_state_dict(module: nn.Module, rules: Sequence[Rule]) -> dict[str, torch.Tensor]:
    """``module``'s state dict under the official names (what :func:`export_official_checkpoint`
    writes)."""
    return {official_name(rules, k): v for k, v in module.state_dict().items()}


# ------------------------------------------------------------------------------------------------
# layouts
# ------------------------------------------------------------------------------------------------

#: ``hint(model, official_name, got_shape, expected_shape) -> text`` appended to a shape error
ShapeHint = Callable[[nn.Module, str, tuple, tuple], str]


def submodule(root: nn.Module, dotted: str) -> nn.Module:
    """``root.a.b`` for ``"a.b"`` (``root`` itself for ``""``)."""
    module = root
    for part in filter(None, dotted.split(".")):
        module = getattr(module, part)
    return module


class _Subset(nn.Module):
    """View of a module restricted to the tensors whose names ``keep`` accepts (one network
    whose tensors the official code splits over two dicts, e.g. a pose encoder and decoder)."""

    def __init__(self, module: nn.Module, keep: Callable[[str], bool]):
        super().__init__()
        self._module = [module]  # a list: not registered as a child
        self._keep = keep

    def state_dict(self, *args, **kwargs):  # type: ignore[override]
        return {k: v for k, v in self._module[0].state_dict().items() if self._keep(k)}

    def load_state_dict(self, state, strict=True):  # type: ignore[override]
        return self._module[0].load_state_dict(state, strict=False)


@dataclass(frozen=True)
class OfficialPart:
    """One ``<module>_state_dict`` of an official file: its dict key, the sub-network of ours it
    holds (a dotted attribute path from the model, ``""`` for the model itself), the name rules,
    and optionally which of that sub-network's tensors it holds (default: all)."""

    file_key: str
    attr: str
    rules: tuple[Rule, ...]
    select: Callable[[str], bool] | None = None

    def under(self, prefix: str) -> OfficialPart:
        """The same part for a model that holds this one's root at ``prefix``."""
        return replace(self, attr=".".join(p for p in (prefix, self.attr) if p))

    def module(self, model: nn.Module) -> nn.Module:
        """The (view of the) sub-network of ``model`` this part loads into and exports from."""
        module = submodule(model, self.attr)
        return module if self.select is None else _Subset(module, self.select)


@dataclass(frozen=True)
class OfficialLayout:
    """The official files of a model: the depth file's parts and optimizer key, the pose file's
    parts and optimizer key.

    :param shape_hint: adds a likely cause to a shape mismatch (:data:`ShapeHint`).
    :param superseded_warnings: warning categories the model's factory emits that the official
        file makes moot (FusionNet's untrained-ScaffNet warning: the file holds the prior);
        :func:`import_official_checkpoint` drops them while building the model.
    """

    depth: tuple[OfficialPart, ...]
    pose: tuple[OfficialPart, ...]
    optimizer_key: str = "optimizer_state_dict"
    pose_optimizer_key: str = "optimizer_state_dict"
    shape_hint: ShapeHint | None = None
    superseded_warnings: tuple[type[Warning], ...] = ()


def official_layout(model: nn.Module) -> OfficialLayout:
    """The model's ``official_layout``; a ``ValueError`` naming the model when it has none."""
    layout = getattr(model, "official_layout", None)
    if not isinstance(layout, OfficialLayout):
        name = getattr(model, "name", type(model).__name__)
        raise ValueError(
            f"model {name!r} has no official checkpoint layout ({type(model).__name__} declares "
            "no official_layout)"
        )
    return layout


# ------------------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------------------


def _strip_module(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    keys = list(state)
    if keys and all(k.startswith("module.") for k in keys):
        return {k[len("module.") :]: v for k, v in state.items()}
    return dict(state)


def load_official_module(
    module: nn.Module,
    rules: Sequence[Rule],
    state: Any,
    *,
    source: str,
    file_key: str,
    hint: Callable[[str, tuple, tuple], str] | None = None,
) -> None:
    """Load an official sub-network state dict into ``module``; raise on the first bad tensor.

    :param hint: ``hint(official_name, got_shape, expected_shape)`` appended to a shape error.
    """
    where = f"{source}: {file_key!r}"
    if not isinstance(state, Mapping):
        raise OfficialCheckpointError(f"{where} is not a state dict (a {type(state).__name__})")
    state = _strip_module(state)
    ours = module.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    used = set()
    for key, tensor in ours.items():
        name = official_name(rules, key)
        if name not in state:
            raise OfficialCheckpointError(f"{where}: missing tensor {name!r} (ours: {key!r})")
        value = state[name]
        if not isinstance(value, torch.Tensor):
            raise OfficialCheckpointError(f"{where}: {name!r} is not a tensor")
        if tuple(value.shape) != tuple(tensor.shape):
            message = (
                f"{where}: tensor {name!r} has shape {list(value.shape)}, "
                f"expected {list(tensor.shape)} (ours: {key!r})"
            )
            if hint is not None:
                message += hint(name, tuple(value.shape), tuple(tensor.shape))
            raise OfficialCheckpointError(message)
        mapped[key] = value.to(dtype=tensor.dtype)
        used.add(name)
    extra = [k for k in state if k not in used]
    if extra:
        raise OfficialCheckpointError(
            f"{where}: unexpected tensor {extra[0]!r} ({len(extra)} in all)"
        )
    module.load_state_dict(mapped, strict=True)


def read_official_file(path: str | Path) -> dict[str, Any]:
    """The dict ``torch.save``'d in an official checkpoint file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"official checkpoint not found: {path}")
    try:
        # tensors and plain containers only: an official file is a dict of state dicts and a
        # step count, and nothing in a downloaded file is unpickled
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt, not a torch file, or it holds other pickled objects
        raise OfficialCheckpointError(
            f"{path}: cannot be read by torch.load(weights_only=True) (tensors and plain "
            f"containers only; re-save its state dicts with torch.save): "
            f"{str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}"
        ) from None
    if not isinstance(payload, dict):
        raise OfficialCheckpointError(
            f"{path}: not an official checkpoint (a {type(payload).__name__})"
        )
    return payload


def _require(payload: Mapping[str, Any], key: str, source: str, kind: str) -> Any:
    if key not in payload:
        found = ", ".join(sorted(k for k in payload if k.endswith("state_dict"))) or "none"
        raise OfficialCheckpointError(
            f"{source}: missing {key!r} — not an official {kind} checkpoint (state dicts found: {found})"
        )
    return payload[key]


def load_official_parts(
    root: nn.Module,
    parts: Sequence[OfficialPart],
    payload: Mapping[str, Any],
    *,
    source: str,
    kind: str,
    hint: Callable[[str, tuple, tuple], str] | None = None,
) -> None:
    """Load every part of an official file's dict ``payload`` into ``root`` (``kind``, e.g.
    ``"kbnet depth"``, names the expected file in the error for a missing dict)."""
    for part in parts:
        state = _require(payload, part.file_key, source, kind)
        load_official_module(
            part.module(root), part.rules, state, source=source, file_key=part.file_key, hint=hint
        )


# ------------------------------------------------------------------------------------------------
# import and export of a whole model
# ------------------------------------------------------------------------------------------------


def _build(model_name: str, setting: str, options: Mapping[str, Any]) -> DepthModel:
    """Build ``model_name`` through the registry; drop the warnings its layout supersedes."""
    try:
        factory = get_registry().model(model_name)
    except UnknownNameError as exc:
        raise ValueError(f"no official checkpoint import for model {model_name!r}: {exc}") from None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = factory(setting, **options)
    layout = official_layout(model)
    for w in caught:
        if not issubclass(w.category, layout.superseded_warnings):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    return model


def import_official_checkpoint(
    model_name: str,
    path_or_paths: str | Path | Sequence[str | Path],
    setting: str,
    **options: Any,
) -> DepthModel:
    """Build ``model_name`` (a registered model whose class declares an ``official_layout``:
    ``voiced``, ``fusionnet``, ``kbnet``) for ``setting`` and load an official checkpoint into it.

    ``path_or_paths`` is the depth checkpoint, or ``[depth, pose]`` (the pose file is optional; a
    model without one keeps a freshly initialised pose network and a warning says so). ``options``
    go to the model factory (e.g. ``min_depth``/``max_depth``: an official checkpoint does not
    record its prediction range). The model's ``after_official_import(info)``, if it has one, runs
    after loading. The model is returned in eval mode with ``import_info`` (files,
    ``train_step``).
    """
    if isinstance(path_or_paths, (str, Path)):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(p) for p in path_or_paths]
    if not 1 <= len(paths) <= 2:
        raise ValueError(
            f"expected a depth checkpoint and optionally a pose checkpoint, got {len(paths)} paths"
        )
    model = _build(model_name, setting, options)
    layout = official_layout(model)
    hint = None
    if layout.shape_hint is not None:
        shape_hint = layout.shape_hint

        def hint(name: str, got: tuple, expected: tuple) -> str:
            return shape_hint(model, name, got, expected)

    depth_payload = read_official_file(paths[0])
    load_official_parts(
        model, layout.depth, depth_payload, source=str(paths[0]), kind=f"{model_name} depth",
        hint=hint,
    )
    info: dict[str, Any] = {
        "depth_checkpoint": str(paths[0]),
        "train_step": depth_payload.get("train_step"),
    }
    if len(paths) == 2:
        pose_payload = read_official_file(paths[1])
        load_official_parts(
            model, layout.pose, pose_payload, source=str(paths[1]), kind=f"{model_name} pose"
        )
        info["pose_checkpoint"] = str(paths[1])
    else:
        warnings.warn(
            f"{model_name}: no pose checkpoint given; the pose network keeps its initialisation",
            stacklevel=2,
        )
    model.import_info = info
    after = getattr(model, "after_official_import", None)
    if after is not None:
        after(info)
    model.eval()
    return model


def export_official_checkpoint(
    model: DepthModel, depth_path: str | Path, pose_path: str | Path | None = None, step: int = 0
) -> None:
    """Write ``model`` as official checkpoint files (its ``official_layout``; empty optimizer
    states)."""
    layout = official_layout(model)
    depth: dict[str, Any] = {"train_step": step, layout.optimizer_key: {}}
    for part in layout.depth:
        depth[part.file_key] = official_state_dict(part.module(model), part.rules)
    torch.save(depth, depth_path)
    if pose_path is not None:
        pose: dict[str, Any] = {"train_step": step, layout.pose_optimizer_key: {}}
        for part in layout.pose:
            pose[part.file_key] = official_state_dict(part.module(model), part.rules)
        torch.save(pose, pose_path)
