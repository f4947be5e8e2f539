"""Command-line tools of the built-in models: ``import-checkpoint`` and ``pretrain-scaffnet``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

SETTINGS = ("indoor", "outdoor")


def import_checkpoint(
    paths: List[Path] = typer.Argument(..., help="official depth checkpoint [and pose checkpoint]"),
    model: str = typer.Option(..., "--model", help="voiced | fusionnet | kbnet"),
    setting: str = typer.Option("indoor", "--setting", help="indoor | outdoor"),
    out: Optional[Path] = typer.Option(None, "--out", help="uncle-bench checkpoint to write"),
) -> None:
    """Load a checkpoint saved by the official code and save it as an uncle-bench checkpoint
    (usable as model.checkpoint, i.e. the stage-1 starting point, and by ``predict``)."""
    from .official_import import import_official_checkpoint

    if setting not in SETTINGS:
        raise typer.BadParameter(f"--setting must be indoor or outdoor, got {setting!r}")
    try:
        net = import_official_checkpoint(model, [str(p) for p in paths], setting)
    except (ValueError, KeyError, FileNotFoundError, RuntimeError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    out = out or Path(f"{model}-{setting}-imported.pt")
    net.save(str(out), extra={"imported_from": [str(p) for p in paths]})
    info = net.describe()
    typer.echo(
        f"imported {model} ({setting}): {info['depth_parameters']:,} depth + "
        f"{info['pose_parameters']:,} pose parameters -> {out}"
    )


def pretrain_scaffnet_command(
    datasets: List[str] = typer.Option(
        ["synthetic-nyu_v2", "synthetic-scannet", "synthetic-void"], "--dataset",
        help="datasets with dense ground truth (repeat the option)",
    ),
    steps: int = typer.Option(2000, "--steps"),
    batch_size: int = typer.Option(8, "--batch-size"),
    lr: float = typer.Option(1e-3, "--lr"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device"),
    out: Path = typer.Option(Path("scaffnet.pt"), "--out"),
) -> None:
    """Train FusionNet's ScaffNet prior supervised on datasets with dense ground truth (the
    synthetic twins by default), for ``--set model.options.scaffnet_checkpoint=OUT``."""
    from tqdm import tqdm

    from uncle_bench.api import get_registry

    from .scaffnet import pretrain_scaffnet

    registry = get_registry()
    adapters = []
    for name in datasets:
        adapter = registry.dataset(name)(None, {})
        adapter.prepare()
        adapters.append(adapter)
    summary = pretrain_scaffnet(
        adapters, steps, batch_size, lr, seed, device, out,
        progress=lambda it=None, **kw: tqdm(it, **kw),
    )
    typer.echo(json.dumps(summary, indent=2, default=str))


COMMANDS = [
    ("import-checkpoint", import_checkpoint, "import an official VOICED/FusionNet/KBNet checkpoint"),
    ("pretrain-scaffnet", pretrain_scaffnet_command, "train FusionNet's ScaffNet prior"),
]
