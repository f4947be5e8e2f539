"""``uncle-bench predict``: a trained model on one user's files, over
:func:`uncle_bench.engine.predict.predict_files`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from uncle_bench.cli.common import fail
from uncle_bench.core.loader import get_registry
from uncle_bench.core.registry import PluginError

__all__ = ["predict"]


def _checkpoint_setting(checkpoint: Path) -> str | None:
    """The setting a checkpoint was saved under, when it records one (a file that is not a
    checkpoint fails with one line naming it)."""
    from uncle_bench.core.checkpoint import CheckpointError, peek_setting

    try:
        return peek_setting(checkpoint)
    except CheckpointError as exc:
        fail(str(exc))


def predict(
    model: str = typer.Option(..., "--model", help="registered model name"),
    checkpoint: Path = typer.Option(..., "--checkpoint", help="uncle-bench checkpoint (stage-K.pt or saved/imported model)"),
    image: Path = typer.Option(..., "--image", help="RGB image (or an official [t-1|t|t+1] triplet)"),
    sparse_depth: Path = typer.Option(
        ..., "--sparse-depth",
        help="single-channel 16-bit PNG (uint16, metres x 256; 8-bit is refused) or float .npy metres",
    ),
    intrinsics: Path = typer.Option(..., "--intrinsics", help=".npy or 3x3 text file"),
    out: Path = typer.Option(Path("depth.npy"), "--out", help=".npy float32 metres or .png uint16 x 256"),
    setting: Optional[str] = typer.Option(None, "--setting", help="default: the checkpoint's"),
    device: str = typer.Option("cpu", "--device"),
) -> None:
    """Run a trained model on one user's files and write the dense depth."""
    from uncle_bench.engine.predict import predict_files

    if not checkpoint.is_file():
        fail(f"checkpoint {checkpoint} does not exist")
    stored = _checkpoint_setting(checkpoint)
    setting = setting or stored or "indoor"
    try:
        net = get_registry().model(model)(setting)
        net.restore(str(checkpoint))
        net.to(device)
        depth = predict_files(net, image, sparse_depth, intrinsics, out)
    except (PluginError, ValueError, FileNotFoundError, OSError) as exc:
        fail(str(exc))
    typer.echo(f"wrote {out}: {depth.shape[0]}x{depth.shape[1]} depth, {depth.min():.3f}-{depth.max():.3f} m")
