"""``uncle-bench submit`` (validate a plugin, run it, write a leaderboard bundle, rebuild the site)
and ``verify`` (check a bundle, and with ``--rerun`` reproduce its runs exactly).

The Python functions behind the commands are :func:`resolve_plugin`, :func:`validate_plugin`,
:func:`run_cells`, :func:`submit` and :func:`uncle_bench.engine.verify.verify_bundle`; the bundle
format is :mod:`uncle_bench.results.bundle`. ``verify_cmd`` is registered as ``uncle-bench
verify-bundle`` and as ``uncle-bench leaderboard verify``.
"""

from __future__ import annotations

import contextlib
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, List, Mapping, Optional, Sequence

import typer

from uncle_bench.cli.common import fail
from uncle_bench.core.registry import (
    PluginError,
    Registries,
    canonical_distribution,
    did_you_mean,
)

__all__ = [
    "DEFAULT_MODELS",
    "DEFAULT_SEQUENCES",
    "DEFAULT_PRESET",
    "DEFAULT_SEEDS",
    "DEFAULT_OUT",
    "DEFAULT_SITE",
    "ResolvedPlugin",
    "SubmitResult",
    "ValidationFailed",
    "resolve_plugin",
    "validate_plugin",
    "run_cells",
    "submit",
    "submit_cmd",
    "verify_cmd",
]

DEFAULT_MODELS = ("scaffold-unet",)
DEFAULT_SEQUENCES = ("synthetic-nyu_v2-scannet-void",)
DEFAULT_PRESET = "smoke"
DEFAULT_SEEDS = (0,)
DEFAULT_OUT = "submissions"
DEFAULT_SITE = "uncle-bench-site"


class ValidationFailed(ValueError):
    """The plugin failed a check of :func:`validate_plugin`; the message names the check."""


# --------------------------------------------------------------------------------------------
# Which plugin
# --------------------------------------------------------------------------------------------


@dataclass
class ResolvedPlugin:
    """An installed plugin: its distribution, version and what it registers."""

    distribution: str
    version: str
    strategies: list[str]
    models: list[str] = field(default_factory=list)

    def describe(self, registry: Registries) -> dict[str, Any]:
        """The bundle's ``plugin`` block."""
        return {
            "distribution": self.distribution,
            "version": self.version,
            "strategies": [
                {"name": s, "uses_dataset_identity":
                    bool(getattr(registry.strategy(s), "uses_dataset_identity", False))}
                for s in self.strategies
            ],
        }


def resolve_plugin(registry: Registries, name: str) -> ResolvedPlugin:
    """The plugin ``name`` stands for: a distribution name (as ``uncle-bench plugins`` lists it;
    ``_``/``-``/case do not matter) or the name of a strategy it registers. Either way the result
    holds every strategy that distribution registers.

    :raises PluginError: no such plugin or strategy (with close matches), the plugin failed to
        load, or it registers no strategy.
    """
    wanted = canonical_distribution(name)
    sources = [s for s in registry.plugins if canonical_distribution(s.distribution) == wanted]
    if not sources and name in registry["strategies"]:
        origin = registry.entry("strategies", name).source
        sources = [s for s in registry.plugins if s.distribution == origin.distribution]
    if not sources:
        failed = [f for f in registry.failures if canonical_distribution(f.source.distribution) == wanted]
        if failed:
            raise PluginError(f"plugin {name!r} is installed but failed to load: {failed[0]}")
        known = sorted({s.distribution for s in registry.plugins})
        hint = did_you_mean(name, known + registry.names("strategies"))
        raise PluginError(f"no installed plugin or strategy {name!r}.{hint} Installed plugins: "
                          f"{', '.join(known)} (pip install yours first; `uncle-bench plugins` "
                          "lists them)")
    registered: dict[str, list[str]] = {}
    for src in sources:
        for kind, names in registry.registered_by(src).items():
            registered.setdefault(kind, []).extend(names)
    strategies = sorted(set(registered.get("strategies", [])))
    if not strategies:
        raise PluginError(f"plugin {sources[0].distribution} registers no strategy (it registers "
                          f"{', '.join(sorted(registered)) or 'nothing'}); submit takes a "
                          "strategy plugin")
    return ResolvedPlugin(sources[0].distribution, sources[0].version, strategies,
                          sorted(set(registered.get("models", []))))


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _loss_term_problem(name: Any, value: Any) -> str | None:
    import torch

    if not isinstance(name, str) or not name:
        return f"a loss term is named {name!r} (expected a non-empty str)"
    if not isinstance(value, torch.Tensor):
        return f"loss term {name!r} is a {type(value).__name__}, not a tensor"
    if value.dim() != 0 or not value.is_floating_point():
        return f"loss term {name!r} is {value.dtype} {tuple(value.shape)}, expected a float scalar"
    if not bool(torch.isfinite(value)):
        return f"loss term {name!r} is not finite ({float(value)!r})"
    return None


def _batch_problem(batch: Any, i: int) -> str | None:
    import torch

    from uncle_bench.api import Batch

    if not isinstance(batch, Batch):
        return f"transform_batches()[{i}] is a {type(batch).__name__}, not a Batch"
    n, _c, h, w = batch.image.shape if batch.image.dim() == 4 else (0, 0, 0, 0)
    if n < 1 or batch.image.shape[1] != 3:
        return f"transform_batches()[{i}].image is {tuple(batch.image.shape)}, expected (N, 3, H, W)"
    shapes = {"prev": (n, 3, h, w), "next": (n, 3, h, w), "sparse_depth": (n, 1, h, w),
              "validity": (n, 1, h, w), "intrinsics": (n, 3, 3)}
    for attr, shape in shapes.items():
        t = getattr(batch, attr)
        if tuple(t.shape) != shape:
            return f"transform_batches()[{i}].{attr} is {tuple(t.shape)}, expected {shape}"
    for attr in ("image", "prev", "next"):
        t = getattr(batch, attr)
        if not bool(torch.isfinite(t).all()) or float(t.min()) < 0 or float(t.max()) > 1:
            return f"transform_batches()[{i}].{attr} is not finite within [0, 1]"
    if not bool(torch.isfinite(batch.sparse_depth).all()) or float(batch.sparse_depth.min()) < 0:
        return f"transform_batches()[{i}].sparse_depth is not finite and >= 0"
    return None


def check_outputs(strategy_cls: type, params: Mapping[str, Any] | None = None) -> None:
    """The strategy's outputs on the tiny datasets and model, stages 1 and 2, hook by hook:
    ``transform_batches`` returns ``Batch`` objects of consistent shapes with images in [0, 1];
    ``loss_terms`` returns named, finite float scalars whose sum has a finite gradient.

    :raises AssertionError: ``strategy 'NAME' failed check outputs: ...``.
    """
    import torch

    from uncle_bench.api.testing import TINY_DATASETS, make_context

    subject = f"strategy {getattr(strategy_cls, 'name', strategy_cls)!r}"

    def failed(message: str) -> AssertionError:
        return AssertionError(f"{subject} failed check outputs: {message}")

    datasets = [cls() for cls in TINY_DATASETS]
    strategy = strategy_cls(dict(params or {}))
    ctx = make_context(stage=1, datasets=datasets)
    model = ctx.model
    try:
        for stage in (1, 2):
            ctx = make_context(model, stage=stage, datasets=datasets)
            strategy.before_stage(ctx)
            batches = strategy.transform_batches([ctx.make_batch(ctx.dataset, [0, 1])], ctx)
            if not isinstance(batches, list) or not batches:
                raise failed(f"stage {stage}: transform_batches() returned {batches!r}, expected "
                             "a non-empty list of Batch")
            for i, b in enumerate(batches):
                if (problem := _batch_problem(b, i)) is not None:
                    raise failed(f"stage {stage}: {problem}")
            depths = [ctx.loss_fn(model, b)[2] for b in batches]
            terms = strategy.loss_terms(batches, depths, ctx)
            if not isinstance(terms, Mapping):
                raise failed(f"stage {stage}: loss_terms() returned a {type(terms).__name__}, "
                             "expected a dict of name -> scalar tensor")
            for name, value in terms.items():
                if (problem := _loss_term_problem(name, value)) is not None:
                    raise failed(f"stage {stage}: {problem}")
            if terms:
                total = torch.stack(list(terms.values())).sum()
                if total.requires_grad:
                    model.zero_grad(set_to_none=True)
                    total.backward()
                    grads = [p.grad for p in model.parameters() if p.grad is not None]
                    if not all(bool(torch.isfinite(g).all()) for g in grads):
                        raise failed(f"stage {stage}: the gradient of loss_terms() is not finite")
                    model.zero_grad(set_to_none=True)
            ctx.step = 1
            strategy.after_step(ctx)
            strategy.after_stage(ctx)
    except AssertionError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of a hook is this check's failure
        raise failed(f"a hook raised {type(exc).__name__}: {exc}") from exc


def validate_plugin(registry: Registries, plugin: ResolvedPlugin, tmp_path: str | Path, *,
                    models: Sequence[str] = (), params: Mapping[str, Mapping[str, Any]] | None = None,
                    echo: Callable[[str], None] = lambda _m: None) -> None:
    """Validate ``plugin`` at smoke size before anything is run for real, and stop at the first
    failure: for each of its strategies the public contract suite
    (:func:`uncle_bench.api.testing.check_strategy`: (a) params, (b) a finite 3-stage run,
    (c) the state_dict round-trip, (d) determinism under a seed, (e) crash-and-resume) and
    :func:`check_outputs` (loss terms finite scalars, batches of the right shapes and ranges);
    for each of its models in ``models``, :func:`uncle_bench.api.testing.check_model` (output
    shapes and ranges, save/restore, a tiny run).

    :param params: strategy name -> the ``strategy.params`` the cells will use.
    :raises ValidationFailed: naming the failed check.
    """
    from uncle_bench.api.testing import check_model, check_strategy

    params = params or {}
    root = Path(tmp_path)
    for name in plugin.strategies:
        cls = registry.strategy(name)
        echo(f"validating strategy {name}: uncle_bench.api.testing.check_strategy (a)-(e)")
        try:
            check_strategy(cls, root / f"strategy-{name}", params=params.get(name))
            echo(f"validating strategy {name}: outputs")
            check_outputs(cls, params.get(name))
        except AssertionError as exc:
            raise ValidationFailed(f"validation failed, nothing was run: {exc}") from None
    for name in plugin.models:
        if name not in models:
            continue
        echo(f"validating model {name}: uncle_bench.api.testing.check_model")
        try:
            check_model(registry.model(name), root / f"model-{name}")
        except AssertionError as exc:
            raise ValidationFailed(f"validation failed, nothing was run: {exc}") from None


# --------------------------------------------------------------------------------------------
# Running the cells
# --------------------------------------------------------------------------------------------


def cell_config(model: str, strategy: str, sequence: str, seed: int, *, preset: str | None,
                config_file: str | Path | None = None, set_items: Sequence[str] = ()):
    """The :class:`RunConfig` of one requested cell (preset <- config file <- the cell <- --set)."""
    from uncle_bench.engine.config import build_config

    overrides = {"model": {"name": model}, "strategy": {"name": strategy}, "sequence": sequence,
                 "seed": seed}
    return build_config(preset=preset, config_file=config_file, overrides=overrides,
                        set_items=list(set_items))


@contextlib.contextmanager
def _keep_threads() -> Iterator[None]:
    import torch

    threads = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def run_cells(registry: Registries, strategies: Sequence[str], *, models: Sequence[str],
              sequences: Sequence[str], seeds: Sequence[int], preset: str | None, db_url: str,
              workdir: str | Path, config_file: str | Path | None = None,
              set_items: Sequence[str] = (), progress: Callable | None = None,
              echo: Callable[[str], None] = lambda _m: None) -> list[str]:
    """Run every model x strategy x sequence x seed with :func:`run_sequence` into ``db_url``;
    return the run ids in that order."""
    from uncle_bench.engine.runner import run_sequence

    configs = [cell_config(m, s, q, n, preset=preset, config_file=config_file,
                           set_items=set_items)
               for m in models for s in strategies for q in sequences for n in seeds]
    run_ids = []
    for i, config in enumerate(configs, start=1):
        echo(f"cell {i}/{len(configs)}: {config.model.name} / {config.strategy.name} / "
             f"{config.sequence} / seed {config.seed} / preset {config.preset}")
        with _keep_threads():
            result = run_sequence(config, db_url=db_url, workdir=workdir, registry=registry,
                                  progress=progress, echo=echo)
        run_ids.append(result.run_id)
    return run_ids


# --------------------------------------------------------------------------------------------
# submit
# --------------------------------------------------------------------------------------------


@dataclass
class SubmitResult:
    bundle_path: Path
    content_hash: str
    run_ids: list[str]
    site_index: Path | None = None


def _build_site(site_dir: Path, bundles_dir: Path, registry: Registries,
                echo: Callable[[str], None]) -> Path | None:
    """Rebuild the site from every bundle in ``bundles_dir``
    (:func:`uncle_bench.reporting.site.build_leaderboard`); a refused bundle there is skipped
    with one line, the rest built."""
    from uncle_bench.reporting.site import build_leaderboard

    summary = build_leaderboard(site_dir, bundles=bundles_dir, registry=registry,
                                skip_rejected=True)
    for line in summary.skipped:  # another bundle in the folder never stops a submission
        echo(f"skipped {line}")
    for note in summary.notes:
        echo(f"note: {note}")
    return site_dir / "index.html"


def bundle_name(distribution: str, version: str, preset: str | None, digest: str) -> str:
    """``uncle-bench-mas-0.1.0-smoke-1a2b3c4d5e6f.json``."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", f"{distribution}-{version}-{preset or 'custom'}")
    return f"{safe}-{digest[:12]}.json"


def submit(plugin_name: str, *, models: Sequence[str] = DEFAULT_MODELS,
           sequences: Sequence[str] = DEFAULT_SEQUENCES, preset: str | None = DEFAULT_PRESET,
           seeds: Sequence[int] = DEFAULT_SEEDS, out: str | Path = DEFAULT_OUT,
           db_url: str | None = None, workdir: str | Path | None = None,
           config_file: str | Path | None = None, set_items: Sequence[str] = (),
           site_dir: str | Path | None = DEFAULT_SITE, registry: Registries | None = None,
           progress: Callable | None = None,
           echo: Callable[[str], None] = lambda _m: None) -> SubmitResult:
    """Validate the plugin, run the requested cells, write the bundle into ``out`` and rebuild
    the site (``site_dir=None``: not). Runs go to ``db_url``/``workdir`` when given, else to a
    temporary folder that is removed afterwards.

    :raises ValidationFailed: a check failed (nothing was run).
    :raises PluginError, ConfigError, BundleError, ...: what the steps raise.
    """
    from uncle_bench.core.loader import get_registry
    from uncle_bench.results.bundle import bundle_runs, make_bundle, save_bundle
    from uncle_bench.results.store import ResultStore

    registry = registry or get_registry()
    plugin = resolve_plugin(registry, plugin_name)
    models, sequences, seeds = list(models), list(sequences), [int(s) for s in seeds]
    if not (models and sequences and seeds):
        raise ValueError("submit needs at least one model, sequence and seed")
    for name in models:
        registry.model(name)
    for name in sequences:
        registry.sequence(name)
    # every cell's config first: a bad --set or --config fails before any check runs
    params = {s: dict(cell_config(models[0], s, sequences[0], seeds[0], preset=preset,
                                  config_file=config_file, set_items=set_items).strategy.params)
              for s in plugin.strategies}
    with tempfile.TemporaryDirectory(prefix="uncle-bench-submit-") as tmp:
        tmp_path = Path(tmp)
        with _keep_threads():
            validate_plugin(registry, plugin, tmp_path / "validate", models=models, params=params,
                            echo=echo)
        db = db_url or str(tmp_path / "results.sqlite")
        run_ids = run_cells(registry, plugin.strategies, models=models, sequences=sequences,
                            seeds=seeds, preset=preset, db_url=db,
                            workdir=workdir or tmp_path / "work", config_file=config_file,
                            set_items=set_items, progress=progress, echo=echo)
        store = ResultStore(db)
        try:
            runs = bundle_runs(store, run_ids)
        finally:
            store.close()
    requested = {"models": models, "strategies": plugin.strategies, "sequences": sequences,
                 "seeds": seeds, "preset": preset}
    bundle = make_bundle(plugin=plugin.describe(registry), requested=requested, runs=runs)
    out = Path(out)
    path = out / bundle_name(plugin.distribution, plugin.version, preset, bundle.content_hash)
    save_bundle(bundle, path)
    echo(f"bundle written: {path}")
    index = _build_site(Path(site_dir), out, registry, echo) if site_dir is not None else None
    if index is not None:
        echo(f"site rebuilt from {out}: {index}")
    return SubmitResult(path, bundle.content_hash, run_ids, index)


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def _split(values: Sequence[str]) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]`` (repeat an option or comma-separate it)."""
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def _seeds(values: Sequence[str]) -> list[int]:
    out = []
    for v in _split(values):
        try:
            seed = int(v)
        except ValueError:
            fail(f"--seeds: {v!r} is not an integer")
        if seed < 0:
            fail(f"--seeds: {seed} is negative")
        out.append(seed)
    return out


def submit_cmd(
    plugin: str = typer.Option(..., "--plugin",
                               help="the plugin's distribution name (uncle-bench plugins) or a "
                               "strategy it registers"),
    models: List[str] = typer.Option([], "--models", help="model names, repeated or "
                                     f"comma-separated (default {','.join(DEFAULT_MODELS)})"),
    sequences: List[str] = typer.Option([], "--sequences", help="sequence names (default "
                                        f"{','.join(DEFAULT_SEQUENCES)})"),
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="smoke | quick | paper"),
    seeds: List[str] = typer.Option([], "--seeds", help="seeds, e.g. 0,1,2 (default 0)"),
    out: Path = typer.Option(Path(DEFAULT_OUT), "--out", help="the bundle goes in this folder"),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML or JSON config file for "
                                          "every cell (e.g. the strategy's params)"),
    set_items: List[str] = typer.Option([], "--set", help="override for every cell, e.g. "
                                        "strategy.params.lambda_mas=2"),
    db: Optional[str] = typer.Option(None, "--db", help="keep the runs in this database "
                                     "(default: a temporary one)"),
    workdir: Optional[Path] = typer.Option(None, "--workdir", help="keep the checkpoints here "
                                           "(default: a temporary folder)"),
    site: Path = typer.Option(Path(DEFAULT_SITE), "--site", help="rebuild the site here from "
                              "every bundle in --out"),
    no_site: bool = typer.Option(False, "--no-site", help="do not rebuild the site"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bars"),
) -> None:
    """Validate an installed strategy plugin, run it on the requested cells and write a
    leaderboard bundle (JSON), then rebuild the site from every bundle in --out."""
    from uncle_bench.cli.run_cmd import RUN_ERRORS, _progress
    from uncle_bench.engine.interrupts import RunInterrupted

    try:
        result = submit(plugin, models=_split(models) or DEFAULT_MODELS,
                        sequences=_split(sequences) or DEFAULT_SEQUENCES, preset=preset,
                        seeds=_seeds(seeds) or DEFAULT_SEEDS, out=out, db_url=db, workdir=workdir,
                        config_file=config, set_items=set_items,
                        site_dir=None if no_site else site, progress=_progress(quiet),
                        echo=typer.echo)
    except RunInterrupted as exc:
        typer.echo(f"error: submission {exc}; no bundle was written", err=True)
        raise typer.Exit(exc.exit_code) from None
    except RUN_ERRORS as exc:
        fail(str(exc))
    typer.echo(f"bundle: {result.bundle_path}")
    if result.site_index is not None:
        typer.echo(f"site: {result.site_index}")


def verify_cmd(
    bundle: Path = typer.Argument(..., help="the bundle (.json) to verify"),
    rerun: bool = typer.Option(False, "--rerun", help="also run its runs again from their "
                               "configs (smoke, quick or custom presets, on the CPU) and compare "
                               "every value exactly"),
    cells: Optional[int] = typer.Option(None, "--cells", min=1, help="with --rerun: only the "
                                        "first K runs"),
    sample: Optional[int] = typer.Option(None, "--sample", min=1, help="with --rerun: K runs "
                                         "chosen by --sample-seed"),
    sample_seed: int = typer.Option(0, "--sample-seed", help="the seed of --sample (the same "
                                    "seed picks the same runs)"),
) -> None:
    """Verify a leaderboard bundle: content hash, complete matrix, harness and protocol version,
    every label against its run's config, no copied runs; with --rerun, run its runs again and
    compare every value exactly. Exit 2 on any failure, and when --rerun reran nothing."""
    from uncle_bench.cli.run_cmd import RUN_ERRORS
    from uncle_bench.engine.verify import verify_bundle

    if (cells is not None or sample is not None) and not rerun:
        fail("--cells and --sample choose the runs of --rerun; add --rerun")
    try:
        result = verify_bundle(bundle, rerun=rerun, cells=cells, sample=sample,
                               sample_seed=sample_seed, echo=typer.echo)
    except RUN_ERRORS as exc:
        fail(str(exc))
    if not result.ok:
        typer.echo(f"error: {result.verdict()}" + (":" if result.differences else ""), err=True)
        for line in result.differences:
            typer.echo(f"  {line}", err=True)
        raise typer.Exit(2)
    typer.echo(result.verdict())
