"""Import checkpoints written by the official code (alexklwong/continual-depth-completion and
alexklwong/calibrated-backprojection-network) into the uncle-bench models.

File layouts (a ``torch.save`` dict per file; depth and pose networks are separate files):

=============  ==================================================================================
file           keys
=============  ==================================================================================
VOICED depth   ``train_step``, ``optimizer_state_dict``, ``encoder_image_state_dict``,
               ``encoder_depth_state_dict``, ``decoder_state_dict``
FusionNet      ``train_step``, ``fusionnet_optimizer_state_dict``,
depth          ``fusionnet_encoder_image_state_dict``, ``fusionnet_encoder_depth_state_dict``,
               ``fusionnet_decoder_state_dict``, and the frozen prior ``scaffnet_encoder_state_dict``,
               ``scaffnet_decoder_depth_state_dict``, ``spatial_pyramid_pool_state_dict``
ScaffNet       ``train_step``, ``scaffnet_optimizer_state_dict``, ``scaffnet_encoder_state_dict``,
               ``scaffnet_decoder_depth_state_dict``, ``spatial_pyramid_pool_state_dict``
KBNet depth    ``train_step``, ``optimizer_state_dict``, ``sparse_to_dense_pool_state_dict``,
               ``encoder_state_dict``, ``decoder_state_dict``
pose (all)     ``train_step``, ``optimizer_state_dict``, ``encoder_state_dict``, ``decoder_state_dict``
=============  ==================================================================================

Name mapping (official -> ours). Every official ``Conv2d`` wrapper holds ``conv`` (the
``nn.Conv2d``) and ``batch_norm``; ours hold ``conv`` and ``bn``, so ``.batch_norm.`` becomes
``.bn.`` everywhere. Then, per sub-network (``{i}``/``{j}``/``{k}`` are indices):

* VGG encoders (VOICED ``encoder_image``/``encoder_depth``, FusionNet
  ``fusionnet_encoder_*``, ScaffNet ``scaffnet_encoder``):
  ``conv1.*`` -> ``stage1.0.*``; ``conv{i}.conv_block.{j}.*`` -> ``stage{i}.{j}.*``.
* Decoders (VOICED ``decoder``, FusionNet ``fusionnet_decoder``, KBNet ``decoder``, ScaffNet
  ``scaffnet_decoder_depth``): ``deconv{k}.deconv.conv.*`` -> ``blocks.{4-k}.up.*``;
  ``deconv{k}.conv.*`` -> ``blocks.{4-k}.fuse.*``; ``output0.*`` / ``output1.*`` -> ``head.*``.
* ScaffNet spatial pyramid pool: ``convs.{i}.*`` -> ``mix.{i}.*``.
* KBNet sparse-to-dense pool: ``pool_convs.{i}.*`` -> ``mix.{i}.*``; ``conv.*`` -> ``fuse.*``.
* KBNet encoder: ``conv0_image.*`` -> ``stem_image.*``; ``conv0_depth.*`` -> ``stem_depth.*``;
  ``calibrated_backprojection{n}.conv_image.conv_block.0.*`` -> ``kb.{n-1}.image_conv.0.*``;
  ``...conv_depth.conv_block.0.*`` -> ``kb.{n-1}.depth_conv.0.*``; ``...proj_depth.*`` ->
  ``kb.{n-1}.proj.*``; ``...conv_fused.*`` -> ``kb.{n-1}.fuse_conv.*``;
  ``conv5_image.conv_block.0.*`` -> ``last_image.0.*``; ``conv5_depth.conv_block.0.*`` ->
  ``last_depth.0.*``.
* ``posenet`` pose network (:class:`uncle_bench.pose.PoseNet`, a flat ``Sequential`` of
  conv, BN, activation): encoder ``conv{i}.conv.weight`` -> ``encoder.{3(i-1)}.weight``,
  ``conv{i}.batch_norm.*`` -> ``encoder.{3(i-1)+1}.*``; decoder ``conv.conv.weight`` ->
  ``decoder.weight``.
* ResNet-18 pose network (:class:`.posenet_resnet.ResNetPoseNet`): encoder ``conv1.*`` ->
  ``stem.*``; ``blocks{s}.{b}.conv1/conv2.*`` -> ``stages.{s-2}.{b}.conv1/conv2.*``;
  ``blocks{s}.{b}.projection.*`` -> ``stages.{s-2}.{b}.shortcut.*``; decoder ``conv.{i}.*`` ->
  ``head.{i}.*``.

Loading checks every tensor: the first one that is missing, mis-shaped or unexpected raises
:class:`OfficialCheckpointError` naming the file, the dict key and the official tensor name (a
KBNet pool-size mismatch also says the checkpoint is probably for the other setting). A
``module.`` prefix (``DataParallel``) is stripped. Images: the official models divide [0, 255]
images by 255 internally; ours take [0, 1] images, so an imported model computes the same
function on ``image / 255``.

:func:`export_official_checkpoint` writes the reverse (our model -> official files).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import torch
from torch import nn

from uncle_bench.api import DepthModel

__all__ = [
    "OfficialCheckpointError",
    "DEPTH_FILE_KEYS",
    "POSE_FILE_KEYS",
    "official_name",
    "official_state_dict",
    "load_official_module",
    "load_official_scaffnet",
    "import_official_checkpoint",
    "export_official_checkpoint",
]


class OfficialCheckpointError(ValueError):
    """An official checkpoint does not fit the model (first bad tensor named)."""


Rule = tuple[str, Callable[[re.Match], str] | str]


def _conv(name: str) -> str:
    """Our ``.bn.`` -> official ``.batch_norm.`` (applied last)."""
    return re.sub(r"(^|\.)bn\.", r"\1batch_norm.", name)


# Rules map OUR names to OFFICIAL names (one direction is enough: both sides are enumerated from
# our module's state dict). Each rule is (regex on our name, replacement); the first match wins.
_VGG: list[Rule] = [
    (r"^stage1\.0\.(.*)$", r"conv1.\1"),
    (r"^stage(\d)\.(\d+)\.(.*)$", r"conv\1.conv_block.\2.\3"),
]
_DECODER: list[Rule] = [
    (r"^blocks\.(\d)\.up\.(.*)$", lambda m: f"deconv{4 - int(m[1])}.deconv.conv.{m[2]}"),
    (r"^blocks\.(\d)\.fuse\.(.*)$", lambda m: f"deconv{4 - int(m[1])}.conv.{m[2]}"),
]
_VOICED_HEAD: list[Rule] = [(r"^head\.(.*)$", r"output1.\1")]
_MULTISCALE_HEAD: list[Rule] = [(r"^head\.(.*)$", r"output0.\1")]
_SPP: list[Rule] = [(r"^mix\.(\d+)\.(.*)$", r"convs.\1.\2")]
_S2D: list[Rule] = [
    (r"^mix\.(\d+)\.(.*)$", r"pool_convs.\1.\2"),
    (r"^fuse\.(.*)$", r"conv.\1"),
]
_KB_PARTS = {
    "image_conv.0": "conv_image.conv_block.0",
    "depth_conv.0": "conv_depth.conv_block.0",
    "proj": "proj_depth",
    "fuse_conv": "conv_fused",
}
_KBNET_ENCODER: list[Rule] = [
    (r"^stem_image\.(.*)$", r"conv0_image.\1"),
    (r"^stem_depth\.(.*)$", r"conv0_depth.\1"),
    (
        r"^kb\.(\d)\.(image_conv\.0|depth_conv\.0|proj|fuse_conv)\.(.*)$",
        lambda m: f"calibrated_backprojection{int(m[1]) + 1}.{_KB_PARTS[m[2]]}.{m[3]}",
    ),
    (r"^last_image\.0\.(.*)$", r"conv5_image.conv_block.0.\1"),
    (r"^last_depth\.0\.(.*)$", r"conv5_depth.conv_block.0.\1"),
]
_POSENET_ENCODER: list[Rule] = [
    (
        r"^(\d+)\.(.*)$",
        lambda m: (
            f"conv{int(m[1]) // 3 + 1}.{'conv' if int(m[1]) % 3 == 0 else 'batch_norm'}.{m[2]}"
        ),
    ),
]
_POSENET_DECODER: list[Rule] = [(r"^weight$", "conv.conv.weight")]
_RESNET_ENCODER: list[Rule] = [
    (r"^stem\.(.*)$", r"conv1.\1"),
    (
        r"^stages\.(\d)\.(\d+)\.shortcut\.(.*)$",
        lambda m: f"blocks{int(m[1]) + 2}.{m[2]}.projection.{m[3]}",
    ),
    (
        r"^stages\.(\d)\.(\d+)\.(conv[12])\.(.*)$",
        lambda m: f"blocks{int(m[1]) + 2}.{m[2]}.{m[3]}.{m[4]}",
    ),
]
_RESNET_DECODER: list[Rule] = [(r"^head\.(\d)\.(.*)$", r"conv.\1.\2")]

RULES: dict[str, list[Rule]] = {
    "vgg": _VGG,
    "voiced_decoder": _DECODER + _VOICED_HEAD,
    "multiscale_decoder": _DECODER + _MULTISCALE_HEAD,
    "spatial_pyramid_pool": _SPP,
    "sparse_to_dense_pool": _S2D,
    "kbnet_encoder": _KBNET_ENCODER,
    "posenet_encoder": _POSENET_ENCODER,
    "posenet_decoder": _POSENET_DECODER,
    "resnet_encoder": _RESNET_ENCODER,
    "resnet_decoder": _RESNET_DECODER,
}


def official_name(component: str, ours: str) -> str:
    """The official tensor name of our tensor ``ours`` in sub-network ``component``."""
    for pattern, replacement in RULES[component]:
        m = re.match(pattern, ours)
        if m:
            name = replacement(m) if callable(replacement) else m.expand(replacement)
            return name if component.startswith("posenet") else _conv(name)
    raise KeyError(f"no official name rule for {component!r} tensor {ours!r}")


def _strip_module(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    keys = list(state)
    if keys and all(k.startswith("module.") for k in keys):
        return {k[len("module.") :]: v for k, v in state.items()}
    return dict(state)


def official_state_dict(module: nn.Module, component: str) -> dict[str, torch.Tensor]:
    """``module``'s state dict under the official names (for :func:`export_official_checkpoint`)."""
    return {official_name(component, k): v for k, v in module.state_dict().items()}


def load_official_module(
    module: nn.Module,
    component: str,
    state: Any,
    *,
    source: str,
    file_key: str,
    hint: Callable[[str, tuple, tuple], str] | None = None,
) -> None:
    """Load an official sub-network state dict into ``module``; raise on the first bad tensor."""
    where = f"{source}: {file_key!r}"
    if not isinstance(state, Mapping):
        raise OfficialCheckpointError(f"{where} is not a state dict (a {type(state).__name__})")
    state = _strip_module(state)
    ours = module.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    used = set()
    for key, tensor in ours.items():
        name = official_name(component, key)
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


def _load_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"official checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # corrupt or not a torch file
        raise OfficialCheckpointError(f"{path}: cannot be read by torch.load: {exc}") from None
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


# (file key, attribute path in our model, component)
DEPTH_FILE_KEYS: dict[str, list[tuple[str, str, str]]] = {
    "voiced": [
        ("encoder_image_state_dict", "depth_net.encoder_image", "vgg"),
        ("encoder_depth_state_dict", "depth_net.encoder_depth", "vgg"),
        ("decoder_state_dict", "depth_net.decoder", "voiced_decoder"),
    ],
    "fusionnet": [
        (
            "spatial_pyramid_pool_state_dict",
            "prior_net.spatial_pyramid_pool",
            "spatial_pyramid_pool",
        ),
        ("scaffnet_encoder_state_dict", "prior_net.encoder", "vgg"),
        ("scaffnet_decoder_depth_state_dict", "prior_net.decoder", "multiscale_decoder"),
        ("fusionnet_encoder_image_state_dict", "depth_net.encoder_image", "vgg"),
        ("fusionnet_encoder_depth_state_dict", "depth_net.encoder_depth", "vgg"),
        ("fusionnet_decoder_state_dict", "depth_net.decoder", "multiscale_decoder"),
    ],
    "kbnet": [
        (
            "sparse_to_dense_pool_state_dict",
            "depth_net.sparse_to_dense_pool",
            "sparse_to_dense_pool",
        ),
        ("encoder_state_dict", "depth_net.encoder", "kbnet_encoder"),
        ("decoder_state_dict", "depth_net.decoder", "multiscale_decoder"),
    ],
}
SCAFFNET_FILE_KEYS = [
    ("spatial_pyramid_pool_state_dict", "spatial_pyramid_pool", "spatial_pyramid_pool"),
    ("scaffnet_encoder_state_dict", "encoder", "vgg"),
    ("scaffnet_decoder_depth_state_dict", "decoder", "multiscale_decoder"),
]
POSE_FILE_KEYS: dict[str, list[tuple[str, str, str]]] = {
    "voiced": [
        ("encoder_state_dict", "pose_net.encoder", "posenet_encoder"),
        ("decoder_state_dict", "pose_net.decoder", "posenet_decoder"),
    ],
    "kbnet": [
        ("encoder_state_dict", "pose_net", "resnet_encoder"),
        ("decoder_state_dict", "pose_net", "resnet_decoder"),
    ],
}
POSE_FILE_KEYS["fusionnet"] = POSE_FILE_KEYS["voiced"]
_OPTIMIZER_KEY = {
    "voiced": "optimizer_state_dict",
    "fusionnet": "fusionnet_optimizer_state_dict",
    "kbnet": "optimizer_state_dict",
}


def _submodule(root: nn.Module, dotted: str) -> nn.Module:
    module = root
    for part in dotted.split("."):
        module = getattr(module, part)
    return module


class _ResNetPart(nn.Module):
    """View of the ResNet pose net restricted to its encoder or decoder tensors."""

    def __init__(self, net: nn.Module, part: str):
        super().__init__()
        self._net = [net]
        self._part = part

    def _keep(self, key: str) -> bool:
        return key.startswith("head.") == (self._part == "decoder")

    def state_dict(self, *args, **kwargs):  # type: ignore[override]
        return {k: v for k, v in self._net[0].state_dict().items() if self._keep(k)}

    def load_state_dict(self, state, strict=True):  # type: ignore[override]
        return self._net[0].load_state_dict(state, strict=False)


def _target(model: nn.Module, attr: str, component: str) -> nn.Module:
    module = _submodule(model, attr)
    if component == "resnet_encoder":
        return _ResNetPart(module, "encoder")
    if component == "resnet_decoder":
        return _ResNetPart(module, "decoder")
    return module


def _pool_hint(model_setting: str):
    def hint(name: str, got: tuple, expected: tuple) -> str:
        if name.startswith("pool_convs.0."):
            other = "outdoor" if model_setting == "indoor" else "indoor"
            return (
                f"; the checkpoint has {got[1]} sparse-to-dense pools, the {model_setting} "
                f"KBNet {expected[1]}: it is probably an {other} checkpoint (use --setting {other})"
            )
        return ""

    return hint


def load_official_scaffnet(scaffnet: nn.Module, payload: Mapping[str, Any], source: str) -> None:
    """Load the ScaffNet tensors of an official ScaffNet or FusionNet checkpoint dict."""
    for file_key, attr, component in SCAFFNET_FILE_KEYS:
        state = _require(payload, file_key, source, "ScaffNet")
        load_official_module(
            _submodule(scaffnet, attr), component, state, source=source, file_key=file_key
        )


def import_official_checkpoint(
    model_name: str,
    path_or_paths: str | Path | Sequence[str | Path],
    setting: str,
    **options: Any,
) -> DepthModel:
    """Build ``model_name`` (``voiced``, ``fusionnet`` or ``kbnet``) for ``setting`` and load an
    official checkpoint into it.

    ``path_or_paths`` is the depth checkpoint, or ``[depth, pose]`` (the pose file is optional; a
    model without one keeps a freshly initialised pose network and a warning says so). ``options``
    go to the model factory (e.g. ``min_depth``/``max_depth``: an official checkpoint does not
    record its prediction range). The model is returned in eval mode with ``import_info``
    (files, ``train_step``).
    """
    from .fusionnet import ScaffNetInitWarning, build_fusionnet
    from .kbnet import build_kbnet
    from .voiced import build_voiced

    builders = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
    if model_name not in builders:
        raise ValueError(
            f"no official checkpoint import for model {model_name!r}; known: {sorted(builders)}"
        )
    if isinstance(path_or_paths, (str, Path)):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(p) for p in path_or_paths]
    if not 1 <= len(paths) <= 2:
        raise ValueError(
            f"expected a depth checkpoint and optionally a pose checkpoint, got {len(paths)} paths"
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScaffNetInitWarning)  # the prior comes from the file
        model = builders[model_name](setting, **options)

    depth_payload = _load_file(paths[0])
    hint = _pool_hint(setting) if model_name == "kbnet" else None
    for file_key, attr, component in DEPTH_FILE_KEYS[model_name]:
        state = _require(depth_payload, file_key, str(paths[0]), f"{model_name} depth")
        load_official_module(
            _target(model, attr, component),
            component,
            state,
            source=str(paths[0]),
            file_key=file_key,
            hint=hint,
        )
    info: dict[str, Any] = {
        "depth_checkpoint": str(paths[0]),
        "train_step": depth_payload.get("train_step"),
    }
    if model_name == "fusionnet":
        model.scaffnet_source = f"{paths[0]} (official FusionNet checkpoint)"
    if len(paths) == 2:
        pose_payload = _load_file(paths[1])
        for file_key, attr, component in POSE_FILE_KEYS[model_name]:
            state = _require(pose_payload, file_key, str(paths[1]), f"{model_name} pose")
            load_official_module(
                _target(model, attr, component),
                component,
                state,
                source=str(paths[1]),
                file_key=file_key,
            )
        info["pose_checkpoint"] = str(paths[1])
    else:
        warnings.warn(
            f"{model_name}: no pose checkpoint given; the pose network keeps its initialisation",
            stacklevel=2,
        )
    model.import_info = info
    model.eval()
    return model


def export_official_checkpoint(
    model: DepthModel, depth_path: str | Path, pose_path: str | Path | None = None, step: int = 0
) -> None:
    """Write ``model`` as official checkpoint files (the layouts above; empty optimizer states)."""
    name = model.name
    if name not in DEPTH_FILE_KEYS:
        raise ValueError(f"no official checkpoint layout for model {name!r}")
    depth: dict[str, Any] = {"train_step": step, _OPTIMIZER_KEY[name]: {}}
    for file_key, attr, component in DEPTH_FILE_KEYS[name]:
        depth[file_key] = official_state_dict(_target(model, attr, component), component)
    torch.save(depth, depth_path)
    if pose_path is not None:
        pose: dict[str, Any] = {"train_step": step, "optimizer_state_dict": {}}
        for file_key, attr, component in POSE_FILE_KEYS[name]:
            pose[file_key] = official_state_dict(_target(model, attr, component), component)
        torch.save(pose, pose_path)
