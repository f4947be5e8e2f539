"""Predicted depth maps per stage (the paper's Figure 3), for ``leaderboard build --depth-maps``.

For one run: the model is rebuilt from the stored configuration (a bundle's with its locations
taken out: no dataset root, nothing read that it names), the untrained model exactly as
the runner initialised it (seed ``derive_seed(seed, "model-init")``), then each stage's
checkpoint from the workdir (:func:`uncle_bench.core.checkpoint.read_model_file`); each runs on
the first ``samples`` evaluation frames of every dataset of the sequence. PNGs (``cv2.imwrite``):
the input image, the ground truth and one prediction per stage, colour-mapped (turbo: near is
blue, far is red; black: no ground truth) with one depth range per frame (the 2nd to 98th
percentile of its valid ground truth and of every stage's prediction), so the stages compare.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from uncle_bench.core.checkpoint import CheckpointError, read_model_file
from uncle_bench.core.options import OptionsError
from uncle_bench.core.registry import PluginError, Registries
from uncle_bench.core.seeding import derive_seed
from uncle_bench.engine.build import build_adapters, build_model
from uncle_bench.engine.config import RunConfig
from uncle_bench.engine.predict import predict_arrays
from uncle_bench.engine.sanitize import safe_config
from uncle_bench.reporting.site.data import SiteRun

__all__ = ["DepthFrame", "DepthMaps", "render_depth_maps"]

_COLORMAP = cv2.COLORMAP_TURBO


@dataclass
class DepthFrame:
    """One evaluation frame: its input, ground truth and prediction per stage (paths relative to
    the run page)."""

    dataset: str
    key: str
    image: str
    ground_truth: str
    depth_range: tuple[float, float]
    #: (stage, label, path)
    predictions: list[tuple[int, str, str]] = field(default_factory=list)


@dataclass
class DepthMaps:
    frames: list[DepthFrame] = field(default_factory=list)
    #: why some or all pictures are missing (one line each)
    notes: list[str] = field(default_factory=list)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def _colour(depth: np.ndarray, lo: float, hi: float, valid: np.ndarray | None = None) -> np.ndarray:
    t = np.clip((depth - lo) / (hi - lo if hi > lo else 1.0), 0.0, 1.0)
    out = cv2.applyColorMap((t * 255).astype(np.uint8), _COLORMAP)
    if valid is not None:
        out[~valid] = 0
    return out


def _write(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")


def _stage_models(run: SiteRun, config: RunConfig, registry: Registries, setting: str,
                  workdir: Path, notes: list[str]):
    """(stage, label, model) for the untrained model and every stage checkpoint found."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derive_seed(config.seed, "model-init"))
        model = build_model(config, registry, setting)
    untrained_ok = True
    if config.model.checkpoint:
        try:
            model.restore(config.model.checkpoint)
        except (FileNotFoundError, CheckpointError) as exc:
            notes.append(f"untrained (initial) model: {exc}")
            untrained_ok = False
    if untrained_ok:
        yield 0, "untrained", model
    datasets = run.datasets
    for st in sorted(run.stages, key=lambda s: s["stage"]):
        k = int(st["stage"])
        if k < 1:
            continue
        stored = st.get("checkpoint") or ""
        path = Path(stored) if Path(stored).is_absolute() else workdir / stored
        if not stored or not path.is_file():
            notes.append(f"stage {k}: checkpoint {path} not found")
            continue
        try:
            weights = read_model_file(path, expect_model=config.model.name, expect_setting=setting)
        except CheckpointError as exc:
            notes.append(f"stage {k}: {exc}")
            continue
        model.load_state_dict(weights.state_dict)
        name = datasets[k - 1] if k - 1 < len(datasets) else "?"
        yield k, f"after stage {k} ({name})", model


def _config(run: SiteRun, notes: list[str]) -> RunConfig | None:
    """The config to rebuild ``run`` from: a database's as it is (the builder's own runs); a
    bundle's made safe (:func:`~uncle_bench.engine.sanitize.safe_config`: its dataset roots
    dropped), or ``None`` (a note says why) when it names a file to read."""
    stored = run.run.get("config") or {}
    if run.source == "database":
        return RunConfig.model_validate(stored)
    safe = safe_config(stored)
    if safe.refused:
        notes.append("not rendered: " + "; ".join(safe.refused))
        return None
    notes.extend(safe.notes)
    return safe.config


def render_depth_maps(run: SiteRun, *, workdir: str | Path, out_dir: str | Path,
                      registry: Registries, samples: int = 2,
                      link_prefix: str = "") -> DepthMaps:
    """Write the PNGs of ``run`` under ``out_dir`` and describe them; anything that cannot be
    done (the model or a dataset not installed, a checkpoint missing) is a note, not an error."""
    result = DepthMaps()
    out_dir, workdir = Path(out_dir), Path(workdir)
    try:
        config = _config(run, result.notes)
        if config is None:
            return result
        adapters = build_adapters(config, registry)
    except (PluginError, OptionsError, ValueError) as exc:
        result.notes.append(f"cannot rebuild the run's datasets: {str(exc).splitlines()[0]}")
        return result
    frames: list[tuple[str, Any, DepthFrame, np.ndarray, np.ndarray]] = []
    predictions: list[tuple[int, str, list[np.ndarray]]] = []
    threads = torch.get_num_threads()
    try:
        for adapter in adapters:
            adapter.prepare()
            protocol = adapter.protocol
            for i in range(min(samples, adapter.num_eval())):
                sample = adapter.eval_sample(i)
                gt = sample.ground_truth[0].numpy().astype(np.float64)
                valid = (gt > protocol.min_depth) & (gt < protocol.max_depth)
                stem = f"{_slug(adapter.name)}-{i}"
                frame = DepthFrame(adapter.name, sample.key or str(i),
                                   f"{link_prefix}{stem}-input.png",
                                   f"{link_prefix}{stem}-gt.png", (0.0, 0.0))
                frames.append((stem, sample, frame, gt, valid))
                result.frames.append(frame)
        setting = adapters[0].setting
        for k, label, model in _stage_models(run, config, registry, setting, workdir,
                                             result.notes):
            depths = [predict_arrays(model, sample.image.permute(1, 2, 0).numpy(),
                                     sample.sparse_depth[0].numpy(), sample.intrinsics.numpy()
                                     ).astype(np.float64)
                      for _, sample, _, _, _ in frames]
            predictions.append((k, label, depths))
    except (PluginError, OptionsError) as exc:
        result.notes.append(f"cannot rebuild the run's model: {str(exc).splitlines()[0]}")
    finally:
        torch.set_num_threads(threads)
    for f, (stem, sample, frame, gt, valid) in enumerate(frames):
        # one colour range per frame, over its ground truth and every stage's prediction
        values = np.concatenate([gt[valid]] + [d[f].ravel() for _, _, d in predictions])
        values = values[np.isfinite(values)]
        lo, hi = ((float(np.percentile(values, 2)), float(np.percentile(values, 98)))
                  if values.size else (0.0, 1.0))
        frame.depth_range = (lo, hi)
        image = (sample.image.permute(1, 2, 0).numpy().clip(0, 1) * 255).astype(np.uint8)
        _write(out_dir / f"{stem}-input.png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        _write(out_dir / f"{stem}-gt.png", _colour(gt, lo, hi, valid))
        for k, label, depths in predictions:
            name = f"{stem}-stage{k}.png"
            _write(out_dir / name, _colour(depths[f], lo, hi))
            frame.predictions.append((k, label, f"{link_prefix}{name}"))
    return result
