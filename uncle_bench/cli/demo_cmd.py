"""``uncle-bench demo``: the embedded benchmark in one command.

Every built-in strategy (those the ``uncle-bench`` distribution registers) with one model on one
synthetic sequence, run in parallel worker processes into one results database, then the static
leaderboard site built from it. The Python function behind it is :func:`run_demo`.

* The twins of the sequence are rendered first, one process per dataset, so the runs start on a
  warm cache and never render the same data twice.
* ``--jobs`` runs go at once, each with ``cores // jobs`` torch threads (at least 1). The thread
  count is part of a result's identity (it is stored with the run), so a demo with other
  ``--jobs`` gives other, equally valid, numbers.
* A strategy whose run is already ``complete`` in the database with the same configuration,
  thread count, harness and protocol version is not run again: a second ``demo`` only rebuilds
  the site.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, List, Optional, Sequence

import typer

from uncle_bench.cli.common import fail
from uncle_bench.core.registry import Registries, did_you_mean
from uncle_bench.results.store import shown_url

__all__ = ["DemoResult", "builtin_strategies", "demo_cmd", "run_demo"]

DEFAULT_MODEL = "scaffold-unet"
DEFAULT_SEQUENCE = "synthetic-nyu_v2-scannet-void"
DEFAULT_PRESET = "quick"
DEFAULT_DB = "uncle-bench-demo.sqlite"
DEFAULT_WORKDIR = "uncle-bench-demo-runs"
DEFAULT_SITE = "uncle-bench-site"
#: the distribution whose strategies the demo runs by default
HARNESS_DISTRIBUTION = "uncle-bench"


@dataclass
class DemoResult:
    """What :func:`run_demo` did: the run id per strategy, which of them were reused from the
    database, the wall time of each phase (seconds) and the site's index page."""

    run_ids: dict[str, str]
    reused: list[str]
    failed: dict[str, str]
    site_index: Path
    times: dict[str, float] = field(default_factory=dict)


def builtin_strategies(registry: Registries) -> list[str]:
    """The strategies the harness itself registers, in registration order."""
    return [n for n in registry.names("strategies")
            if registry.entry("strategies", n).source.distribution == HARNESS_DISTRIBUTION]


def _threads_per_job(jobs: int) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, (cores or 1) // max(1, jobs))


def _config(model: str, strategy: str, sequence: str, preset: str, seed: int, threads: int,
            set_items: Sequence[str]):
    from uncle_bench.engine.config import build_config

    overrides = {"model": {"name": model}, "strategy": {"name": strategy}, "sequence": sequence,
                 "seed": seed, "num_threads": threads}
    return build_config(preset=preset, overrides=overrides, set_items=list(set_items))


def _finished(db: str, config) -> str | None:
    """The id of a complete run of ``config`` (same hash, threads, harness, protocol), if any."""
    import uncle_bench
    from uncle_bench.evaluation.specs import PROTOCOL_VERSION
    from uncle_bench.results.store import ResultStore

    store = ResultStore(db)
    try:
        for run in store.runs():
            if (run["status"] == "complete" and run["config_hash"] == config.hash()
                    and run.get("num_threads") == config.num_threads
                    and run.get("harness_version") == uncle_bench.__version__
                    and run.get("protocol_version") == PROTOCOL_VERSION):
                return run["id"]
    finally:
        store.close()
    return None


def _prepare_worker(name: str, root: str | None, options: dict) -> float:
    """Render (or check) one dataset's cache in a worker process; return its seconds."""
    from uncle_bench.core.loader import get_registry

    started = time.perf_counter()
    get_registry().dataset(name)(root, options).prepare()
    return time.perf_counter() - started


def _run_worker(model: str, strategy: str, sequence: str, preset: str, seed: int, threads: int,
                set_items: list[str], db: str, workdir: str) -> tuple[str, float]:
    """One strategy's run in a worker process; return its run id and seconds."""
    from uncle_bench.engine.runner import run_sequence

    config = _config(model, strategy, sequence, preset, seed, threads, set_items)
    result = run_sequence(config, db_url=db, workdir=workdir)
    return result.run_id, result.wall_time_s


def _check_names(registry: Registries, kind: str, names: Sequence[str]) -> None:
    known = registry.names(kind)
    singular = {"strategies": "strategy"}.get(kind, kind[:-1])
    for name in names:
        if name not in known:
            raise ValueError(f"unknown {singular} {name!r}.{did_you_mean(name, known)}")


def run_demo(*, model: str = DEFAULT_MODEL, sequence: str = DEFAULT_SEQUENCE,
             preset: str = DEFAULT_PRESET, strategies: Sequence[str] | None = None, seed: int = 0,
             jobs: int | None = None, db: str = DEFAULT_DB, workdir: str | Path = DEFAULT_WORKDIR,
             site: str | Path = DEFAULT_SITE, set_items: Sequence[str] = (),
             registry: Registries | None = None,
             echo: Callable[[str], None] = lambda _m: None) -> DemoResult:
    """Run ``strategies`` (default: :func:`builtin_strategies`) with ``model`` on ``sequence``
    under ``preset``, ``jobs`` at a time, into ``db``; then build the site into ``site``.

    A run that fails is reported in :attr:`DemoResult.failed` (strategy -> error) and the others
    go on; the site shows what finished.
    """
    from uncle_bench.core.loader import get_registry
    from uncle_bench.reporting.site import DepthMapOptions, build_leaderboard

    registry = registry or get_registry()
    strategies = list(strategies) if strategies else builtin_strategies(registry)
    _check_names(registry, "models", [model])
    _check_names(registry, "strategies", strategies)
    _check_names(registry, "sequences", [sequence])
    jobs = max(1, min(jobs or (os.cpu_count() or 1), len(strategies)))
    threads = _threads_per_job(jobs)
    configs = {s: _config(model, s, sequence, preset, seed, threads, set_items) for s in strategies}
    times: dict[str, float] = {}
    run_ids: dict[str, str] = {}
    reused: list[str] = []
    failed: dict[str, str] = {}
    todo = []
    for s, config in configs.items():
        done = _finished(db, config)
        if done:
            run_ids[s] = done
            reused.append(s)
            echo(f"{s}: complete run {done} reused from {shown_url(db)}")
        else:
            todo.append(s)
    started = time.perf_counter()
    context = get_context("spawn")  # torch and fork do not mix
    if todo:
        first = configs[todo[0]]
        datasets = registry.sequence(first.sequence)
        dcfgs = [first.data.for_dataset(d) for d in datasets]
        echo(f"preparing {', '.join(datasets)} ({min(jobs, len(datasets))} processes)")
        with ProcessPoolExecutor(min(jobs, len(datasets)), mp_context=context) as pool:
            for d, seconds in zip(datasets, pool.map(_prepare_worker, datasets,
                                                    [c.root for c in dcfgs],
                                                    [dict(c.options) for c in dcfgs])):
                echo(f"  {d} ready in {seconds:.1f} s")
    times["prepare"] = time.perf_counter() - started
    started = time.perf_counter()
    if todo:
        echo(f"running {len(todo)} strategies, {jobs} at a time, {threads} torch thread(s) each: "
             f"{', '.join(todo)}")
        with ProcessPoolExecutor(jobs, mp_context=context) as pool:
            futures = {pool.submit(_run_worker, model, s, sequence, preset, seed, threads,
                                   list(set_items), db, str(workdir)): s for s in todo}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    s = futures[future]
                    try:
                        run_ids[s], seconds = future.result()
                    except Exception as exc:  # noqa: BLE001 - reported, the others go on
                        failed[s] = f"{type(exc).__name__}: {exc}"
                        echo(f"{s}: FAILED: {failed[s]}")
                    else:
                        times[s] = seconds
                        echo(f"{s}: run {run_ids[s]} complete in {seconds:.1f} s")
    times["runs"] = time.perf_counter() - started
    started = time.perf_counter()
    summary = build_leaderboard(site, db=db, registry=registry,
                                depth_maps=DepthMapOptions(Path(workdir), 2))
    times["site"] = time.perf_counter() - started
    return DemoResult(run_ids=run_ids, reused=reused, failed=failed,
                      site_index=(Path(summary.out) / "index.html").resolve(), times=times)


def demo_cmd(
    model: str = typer.Option(DEFAULT_MODEL, "--model", help="registered model name"),
    sequence: str = typer.Option(DEFAULT_SEQUENCE, "--sequence", help="registered sequence"),
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="smoke | quick | paper"),
    strategies: Optional[str] = typer.Option(
        None, "--strategies", help="comma-separated; default: every built-in strategy"
    ),
    seed: int = typer.Option(0, "--seed"),
    jobs: Optional[int] = typer.Option(None, "--jobs", min=1, help="runs at once (default: cores)"),
    db: str = typer.Option(DEFAULT_DB, "--db", help="SQLAlchemy URL or SQLite file path"),
    workdir: Path = typer.Option(Path(DEFAULT_WORKDIR), "--workdir", help="checkpoints go here"),
    site: Path = typer.Option(Path(DEFAULT_SITE), "--site", help="the site is written here"),
    set_items: List[str] = typer.Option([], "--set", help="override, e.g. train.batch_size=8"),
) -> None:
    """Run every built-in strategy on one synthetic sequence, then build the leaderboard site."""
    from uncle_bench.engine.config import ConfigError

    names = [s.strip() for s in strategies.split(",") if s.strip()] if strategies else None
    started = time.perf_counter()
    try:
        result = run_demo(model=model, sequence=sequence, preset=preset, strategies=names,
                          seed=seed, jobs=jobs, db=db, workdir=workdir, site=site,
                          set_items=set_items, echo=typer.echo)
    except (ConfigError, ValueError, OSError) as exc:
        fail(str(exc))
    total = time.perf_counter() - started
    phases = ", ".join(f"{k} {result.times[k]:.1f} s" for k in ("prepare", "runs", "site"))
    typer.echo(f"\n{len(result.run_ids)} runs in {shown_url(db)} ({len(result.reused)} reused); "
               f"demo took {total:.1f} s ({phases})")
    typer.echo(f"site: {result.site_index}")
    if result.failed:
        fail(f"{len(result.failed)} run(s) failed: {', '.join(result.failed)}")
