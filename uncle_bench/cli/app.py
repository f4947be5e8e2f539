"""``uncle-bench``: a thin command line over the Python API (``uncle_bench.engine.runner`` and friends)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Optional

import typer

from uncle_bench.core.loader import get_registry
from uncle_bench.core.registry import KINDS, PluginError
from uncle_bench.engine.config import ConfigError, build_config

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)

DEFAULT_DB = "uncle-bench-results.sqlite"
DEFAULT_WORKDIR = "uncle-bench-work"


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


@app.command("ls")
def ls(kind: str = typer.Argument(..., help="models | strategies | datasets | sequences")) -> None:
    """Print the registered names of one kind, one per line."""
    if kind not in KINDS:
        _fail(f"unknown kind {kind!r}; expected one of {', '.join(KINDS)}")
    for name in get_registry().names(kind):
        typer.echo(name)


@app.command("plugins")
def plugins(as_json: bool = typer.Option(False, "--json", help="machine-readable output")) -> None:
    """List each loaded plugin with its distribution, version and what it registers."""
    registry = get_registry()
    rows = []
    for src in registry.plugins:
        rows.append(
            {
                "distribution": src.distribution,
                "version": src.version,
                "entry_point": src.entry_point,
                "registers": registry.registered_by(src),
            }
        )
    failures = [
        {"distribution": f.source.distribution, "version": f.source.version,
         "entry_point": f.source.entry_point, "error": f"{type(f.error).__name__}: {f.error}"}
        for f in registry.failures
    ]
    if as_json:
        typer.echo(json.dumps({"plugins": rows, "failures": failures}, indent=2))
        return
    for row in rows:
        typer.echo(f"{row['distribution']} {row['version']}  [{row['entry_point']}]")
        for kind, names in row["registers"].items():
            typer.echo(f"    {kind}: {', '.join(names)}")
    for f in failures:
        typer.echo(f"FAILED {f['distribution']} {f['version']} [{f['entry_point']}]: {f['error']}")


@app.command("run")
def run(
    model: Optional[str] = typer.Option(None, "--model", help="registered model name"),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="registered strategy name"),
    sequence: Optional[str] = typer.Option(None, "--sequence", help="registered sequence name"),
    preset: Optional[str] = typer.Option(None, "--preset", help="smoke | quick | paper"),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML or JSON config file"),
    seed: Optional[int] = typer.Option(None, "--seed"),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    workdir: Path = typer.Option(Path(DEFAULT_WORKDIR), "--workdir", help="checkpoints go here"),
    device: Optional[str] = typer.Option(None, "--device", help="cpu | cuda | auto"),
    set_items: List[str] = typer.Option([], "--set", help="override, e.g. train.batch_size=8"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
    resume: Optional[str] = typer.Option(
        None, "--resume", help="continue this run id after its last finished stage"
    ),
) -> None:
    """Train a model through a sequence and evaluate after every stage."""
    from tqdm import tqdm

    from uncle_bench.engine.runner import resume_run, run_sequence
    from uncle_bench.evaluation.specs import METRICS
    from uncle_bench.reporting.tables import format_matrix, format_summary

    overrides: dict = {}
    if model:
        overrides["model"] = {"name": model}
    if strategy:
        overrides["strategy"] = {"name": strategy}
    if sequence:
        overrides["sequence"] = sequence
    if seed is not None:
        overrides["seed"] = seed
    if device:
        overrides["device"] = device
    progress = None if quiet else (lambda it=None, **kw: tqdm(it, leave=True, dynamic_ncols=True, **kw))
    try:
        if resume:
            if overrides or config or preset or set_items:
                _fail("--resume takes the run's stored configuration; drop the other run options")
            result = resume_run(resume, db_url=db, workdir=workdir, progress=progress, echo=typer.echo)
        else:
            cfg = build_config(preset=preset, config_file=config, overrides=overrides, set_items=set_items)
            result = run_sequence(cfg, db_url=db, workdir=workdir, progress=progress, echo=typer.echo)
    except (ConfigError, PluginError, ValueError, FileNotFoundError, RuntimeError) as exc:
        _fail(str(exc))
    typer.echo("")
    for metric in METRICS:
        typer.echo(format_matrix(result.matrices[metric], result.datasets, metric))
        typer.echo("")
    typer.echo(format_summary(result.summary))
    typer.echo(f"\nrun {result.run_id} written to {db} in {result.wall_time_s:.1f} s")


@app.command("report")
def report(
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    fmt: str = typer.Option("csv", "--format", help="csv | json | markdown"),
    table: str = typer.Option("long", "--table", help="long | summary"),
    run_id: Optional[str] = typer.Option(None, "--run", help="only this run"),
) -> None:
    """Print results: tidy long rows, or one summary row per (run, metric)."""
    from uncle_bench.reporting.tables import long_table, summary_table
    from uncle_bench.results.store import ResultStore, normalize_url

    url = normalize_url(db)
    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).exists():
        _fail(f"results database {db} does not exist")
    store = ResultStore(url)
    rows = store.long_rows(run_id)
    store.close()
    if table == "long":
        df = long_table(rows)
    elif table == "summary":
        df = summary_table(rows)
    else:
        _fail(f"unknown --table {table!r}; expected long or summary")
    if fmt == "csv":
        sys.stdout.write(df.to_csv(index=False))
    elif fmt == "json":
        sys.stdout.write(df.to_json(orient="records", indent=2) + "\n")
    elif fmt == "markdown":
        sys.stdout.write(df.to_string(index=False) + "\n")
    else:
        _fail(f"unknown --format {fmt!r}; expected csv, json or markdown")


@app.command("info")
def info(
    kind: str = typer.Argument(..., help="model | strategy"),
    name: str = typer.Argument(..., help="registered model or strategy name"),
    setting: str = typer.Option("indoor", "--setting", help="indoor | outdoor (models)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """A model's parameter counts (trainable depth network, frozen parts, pose network) and
    configuration, or a strategy's hyper-parameters with their defaults."""
    if kind == "strategy":
        _strategy_info(name, as_json)
        return
    if kind != "model":
        _fail(f"info supports 'model' and 'strategy', got {kind!r}")
    if setting not in ("indoor", "outdoor"):
        _fail(f"--setting must be indoor or outdoor, got {setting!r}")
    try:
        model = get_registry().model(name)(setting)
    except (PluginError, ValueError) as exc:
        _fail(str(exc))
    data = model.describe()
    if as_json:
        typer.echo(json.dumps(data, indent=2, sort_keys=True, default=str))
        return
    for key, value in data.items():
        typer.echo(f"{key}: {value}")


def _strategy_info(name: str, as_json: bool) -> None:
    registry = get_registry()
    try:
        cls = registry.strategy(name)
    except PluginError as exc:
        _fail(str(exc))
    params = cls.Params.describe()
    summary = registry.entry("strategies", name).description or (cls.__doc__ or "").strip().split("\n")[0]
    if as_json:
        data = {"name": name, "summary": summary, "params": params}
        typer.echo(json.dumps(data, indent=2, default=str))
        return
    typer.echo(f"{name}: {summary}")
    if not params:
        typer.echo("  no hyper-parameters")
    for p in params:
        default = "required" if p["required"] else f"default {p['default']!r}"
        typer.echo(f"  strategy.params.{p['name']} ({p['type']}, {default})")
        if p["description"]:
            typer.echo(f"      {p['description']}")


@app.command("predict")
def predict(
    model: str = typer.Option(..., "--model", help="registered model name"),
    checkpoint: Path = typer.Option(..., "--checkpoint", help="uncle-bench checkpoint (stage-K.pt or saved/imported model)"),
    image: Path = typer.Option(..., "--image", help="RGB image (or an official [t-1|t|t+1] triplet)"),
    sparse_depth: Path = typer.Option(..., "--sparse-depth", help="uint16 PNG, metres x 256"),
    intrinsics: Path = typer.Option(..., "--intrinsics", help=".npy or 3x3 text file"),
    out: Path = typer.Option(Path("depth.npy"), "--out", help=".npy float32 metres or .png uint16 x 256"),
    setting: Optional[str] = typer.Option(None, "--setting", help="default: the checkpoint's"),
    device: str = typer.Option("cpu", "--device"),
) -> None:
    """Run a trained model on one user's files and write the dense depth."""
    import torch

    from uncle_bench.engine.predict import predict_files

    if not checkpoint.is_file():
        _fail(f"checkpoint {checkpoint} does not exist")
    payload = torch.load(checkpoint, map_location="cpu", weights_only=False)
    setting = setting or (payload.get("setting") if isinstance(payload, dict) else None) or "indoor"
    try:
        net = get_registry().model(model)(setting)
        net.restore(str(checkpoint))
        net.to(device)
        depth = predict_files(net, image, sparse_depth, intrinsics, out)
    except (PluginError, ValueError, FileNotFoundError, OSError) as exc:
        _fail(str(exc))
    typer.echo(f"wrote {out}: {depth.shape[0]}x{depth.shape[1]} depth, {depth.min():.3f}-{depth.max():.3f} m")


CORE_COMMANDS = {"ls", "plugins", "run", "report", "info", "predict"}


def add_plugin_commands(target: typer.Typer = app) -> None:
    """Add the sub-commands plugins registered (hook ``uncle_bench_register_commands``)."""
    registry = get_registry()
    existing = {c.name for c in target.registered_commands}
    for name in registry.names("commands"):
        if name in CORE_COMMANDS:
            entry = registry.entry("commands", name)
            raise PluginError(f"{entry.source} registers command {name!r}, a core command")
        if name not in existing:
            entry = registry.entry("commands", name)
            target.command(name, help=entry.description or None)(entry.obj)


def main() -> None:  # console-script entry point
    add_plugin_commands(app)
    app()


if __name__ == "__main__":
    main()
