"""CMP: Replay with a buffer chosen by representation dissimilarity (paper §3, "Optimal Memory
Buffer Retention Strategy", after Kang et al. 2024).

Training is Experience Replay (:mod:`.replay`: same composition, crops, loss and references-only
buffer); only the choice of each dataset's buffer differs. After stage k, dataset D_k is retained
by one pass:

1. its training samples are visited in a seeded random order
   (``derive_seed(buffer_seed or run seed, "cmp-buffer", stage, dataset)``), in batches of
   ``selection_batch_size`` (default ``train.batch_size``), full frames;
2. each batch is embedded by the representation encoder; the batch embedding is the mean of its
   samples' embeddings;
3. the first batch is stored; each next batch is compared (cosine similarity) with **one stored
   batch of this dataset's buffer drawn at random** (same generator) and appended when the
   similarity is **below** ``threshold`` (delta; 0.9935 as the official code);
4. the pass stops when the buffer holds ``buffer_size`` samples (the last batch is truncated).
   If the dataset runs out first and ``top_up`` (default), the buffer is filled with the rejected
   batches of lowest similarity, so every dataset contributes ``buffer_size`` samples as in Replay.

Every stored batch keeps its record: indices, keys, similarity, the stored batch it was compared
with and why it was kept (``first``, ``dissimilar`` or ``top_up``).

**Encoder** (``encoder``):

* ``"model"`` (default, needs no outside weights): the depth model's own image encoder at the end
  of the stage. The module is ``encoder_module`` (a dotted path inside the model) when given, else
  the first of ``model.image_encoder``, ``model.encoder_image``, ``model.depth_net.image_encoder``,
  ``model.depth_net.encoder_image`` that exists, else the first child module of ``model.depth_net``
  whose name contains "encoder" (KBNet's joint image+depth encoder), else its first child module.
  A forward hook captures the module's output during ``model.forward_depth`` (the forward stops
  there); the deepest feature map of that output (the 4-D tensor of smallest spatial size, e.g.
  the latent of a ``(latent, skips)`` pair) is global-average-pooled into one vector per sample.
* ``"resnet50"``: an ImageNet ResNet-50 (2048-d pooled features), as the official code, loaded from
  the local torchvision-style state dict ``resnet50_weights`` (torchvision is not needed; a missing
  file is an error when the strategy is built). Input: the centre 224 x 224 crop (the whole frame
  along an axis shorter than 224); ``resnet50_input="imagenet"`` (default) normalises with the
  ImageNet mean/std, ``"official"`` feeds [0, 255] values unnormalised as the official code does.

Differences from the official code (not copied): it compares each *training-step* batch with one
mean embedding of all *previous* buffers, logs the kept batches every epoch (duplicates), draws the
next buffer as 64 random samples of that log, and never optimises the first dataset's buffer; it
runs inside training. Here the pass is after the stage, over the retained dataset, against that
dataset's own stored batches, as the paper describes, and it is applied to every dataset.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from uncle_bench.api import Batch, DepthModel, StageContext, derive_seed

from .replay import Replay, ReplayParams

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_ENCODER_CANDIDATES = (
    "image_encoder",
    "encoder_image",
    "depth_net.image_encoder",
    "depth_net.encoder_image",
)


class CMPParams(ReplayParams):
    threshold: float = Field(
        0.9935, ge=-1.0, le=1.0,
        description="delta: a batch is kept when its cosine similarity to a stored batch is below it",
    )
    encoder: Literal["model", "resnet50"] = Field(
        "model", description="representation encoder: the depth model's image encoder or ResNet-50"
    )
    encoder_module: str | None = Field(
        None, description="dotted path of the module to embed with (encoder='model'); None = auto"
    )
    resnet50_weights: str | None = Field(
        None, description="local torchvision-style resnet50 state dict (encoder='resnet50')"
    )
    resnet50_input: Literal["imagenet", "official"] = Field(
        "imagenet", description="imagenet: mean/std normalised; official: [0, 255] unnormalised"
    )
    selection_batch_size: int | None = Field(
        None, ge=1, description="batch size of the selection pass; None = train.batch_size"
    )
    top_up: bool = Field(
        True, description="fill a short buffer with the least similar rejected batches"
    )

    @model_validator(mode="after")
    def _weights_given(self) -> "CMPParams":
        if self.encoder == "resnet50" and not self.resnet50_weights:
            raise ValueError("encoder='resnet50' needs resnet50_weights (a local state-dict file)")
        return self


class _Captured(Exception):
    """Raised by the forward hook to stop the depth forward once the encoder has run."""


def _resolve(model: nn.Module, path: str) -> nn.Module | None:
    obj: Any = model
    for part in path.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj if isinstance(obj, nn.Module) else None


def encoder_module(model: DepthModel, path: str | None = None) -> nn.Module:
    """The module whose output CMP pools (see the module docstring for the search order)."""
    if path:
        module = _resolve(model, path)
        if module is None:
            raise ValueError(f"CMP: model {type(model).__name__} has no module {path!r} (encoder_module)")
        return module
    for candidate in _ENCODER_CANDIDATES:
        module = _resolve(model, candidate)
        if module is not None:
            return module
    depth_net = getattr(model, "depth_net", None)
    children = list(depth_net.named_children()) if isinstance(depth_net, nn.Module) else []
    if not children:
        raise ValueError(
            f"CMP: cannot find an image encoder in model {type(model).__name__}; set encoder_module"
        )
    encoders = [m for n, m in children if "encoder" in n.lower()]
    return encoders[0] if encoders else children[0][1]


def _deepest_map(output: Any) -> torch.Tensor:
    tensors: list[torch.Tensor] = []

    def walk(x):
        if isinstance(x, torch.Tensor):
            tensors.append(x)
        elif isinstance(x, (list, tuple)):
            for item in x:
                walk(item)
        elif isinstance(x, dict):
            for item in x.values():
                walk(item)

    walk(output)
    maps = [t for t in tensors if t.dim() == 4]
    if maps:  # the deepest level: the smallest spatial size (the last one among equals)
        smallest = min(t.shape[-2] * t.shape[-1] for t in maps)
        return [t for t in maps if t.shape[-2] * t.shape[-1] == smallest][-1]
    flat = [t for t in tensors if t.dim() == 2]
    if not flat:
        raise ValueError("CMP: the encoder module returned no (N, C, H, W) or (N, C) tensor")
    return flat[-1]


def embed_with_model(model: DepthModel, module: nn.Module, batch: Batch) -> torch.Tensor:
    """``(N, C)`` embeddings: the pooled output of ``module`` during ``model.forward_depth``."""
    captured: dict[str, Any] = {}

    def hook(_module, _inputs, output):
        captured["output"] = output
        raise _Captured

    handle = module.register_forward_hook(hook)
    try:
        model.forward_depth(batch.image, batch.sparse_depth, batch.validity, batch.intrinsics)
    except _Captured:
        pass
    finally:
        handle.remove()
    if "output" not in captured:
        raise ValueError(f"CMP: module {type(module).__name__} was not called by forward_depth")
    features = _deepest_map(captured["output"])
    if features.dim() == 4:
        features = features.mean(dim=(2, 3))
    return features.flatten(1).float()


def center_crop(image: torch.Tensor, size: int = 224) -> torch.Tensor:
    h, w = image.shape[-2:]
    ch, cw = min(size, h), min(size, w)
    y0, x0 = (h - ch) // 2, (w - cw) // 2
    return image[..., y0 : y0 + ch, x0 : x0 + cw]


class CMP(Replay):
    """Replay with a dissimilarity-selected buffer; the module docstring lists the choices."""

    name = "cmp"
    Params = CMPParams

    def __init__(self, params=None):
        super().__init__(params)
        self._resnet = None
        if self.params.encoder == "resnet50":
            from .resnet import load_resnet50

            self._resnet = load_resnet50(self.params.resnet50_weights)  # fails early if missing

    def embed(self, ctx: StageContext, batch: Batch) -> torch.Tensor:
        """``(N, C)`` embeddings of ``batch`` with the configured encoder."""
        if self._resnet is not None:
            net = self._resnet.to(ctx.device)
            x = center_crop(batch.image)
            if self.params.resnet50_input == "official":
                x = x * 255.0
            else:
                mean = x.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
                std = x.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
                x = (x - mean) / std
            return net.features(x).float()
        return embed_with_model(ctx.model, encoder_module(ctx.model, self.params.encoder_module), batch)

    def select_buffer(self, ctx: StageContext) -> dict[str, Any]:
        adapter = ctx.dataset
        n = adapter.num_train()
        size = min(self.params.buffer_size, n)
        delta = self.params.threshold
        g = torch.Generator().manual_seed(
            derive_seed(self._buffer_seed(ctx), "cmp-buffer", ctx.stage, adapter.name)
        )
        order = torch.randperm(n, generator=g).tolist()
        bs = self.params.selection_batch_size or ctx.batch_size
        chunks = [order[i : i + bs] for i in range(0, n, bs)]
        stored: list[dict[str, Any]] = []
        embeddings: list[torch.Tensor] = []
        rejected: list[dict[str, Any]] = []
        count = 0
        model = ctx.model
        was_training = model.training
        model.eval()
        bar = ctx.progress(chunks, desc=f"{self.name} buffer {adapter.name}", total=len(chunks))
        try:
            with torch.no_grad():
                for chunk in bar:
                    if count >= size:
                        break
                    batch = ctx.make_batch(adapter, chunk)
                    emb = self.embed(ctx, batch).mean(0)
                    record = {"indices": list(chunk), "keys": list(batch.keys)}
                    if not stored:
                        record.update(similarity=None, compared_with=None, reason="first")
                    else:
                        j = int(torch.randint(len(stored), (1,), generator=g))
                        sim = float(F.cosine_similarity(emb, embeddings[j], dim=0))
                        record.update(similarity=sim, compared_with=j)
                        if sim >= delta:
                            rejected.append(record)
                            continue
                        record["reason"] = "dissimilar"
                    take = min(len(chunk), size - count)
                    record["indices"], record["keys"] = record["indices"][:take], record["keys"][:take]
                    stored.append(record)
                    embeddings.append(emb)
                    count += take
        finally:
            close = getattr(bar, "close", None)
            if callable(close):
                close()
            model.train(was_training)
        if count < size and self.params.top_up:
            for record in sorted(rejected, key=lambda r: r["similarity"]):
                if count >= size:
                    break
                take = min(len(record["indices"]), size - count)
                stored.append(
                    dict(record, indices=record["indices"][:take], keys=record["keys"][:take], reason="top_up")
                )
                count += take
        indices = [i for r in stored for i in r["indices"]]
        keys = [k for r in stored for k in r["keys"]]
        return {
            "stage": ctx.stage,
            "dataset": adapter.name,
            "indices": indices,
            "keys": keys,
            "threshold": delta,
            "encoder": self.params.encoder,
            "selection": stored,
        }
