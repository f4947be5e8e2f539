"""Where the time goes: medians of the hot paths, their FLOPs and the share of the machine's peak.

Sections (``--sections``, comma list; default ``peak,step,infer,fisher,eval``):

* ``peak``: the machine's fp32 peak, a large matrix multiply (``--peak-size``, default 2048)
  on the same device and threads; every GFLOP/s figure below is also given as a share of it.
* ``step``: one training step of each model (``--models``, default the paper's three plus
  scaffold-unet) at each row (``--rows``: ``synthetic`` 48x64 b8, ``synthetic-outdoor`` 48x160 b8,
  ``indoor`` 416x512, ``outdoor`` 320x768 at ``--batch``, default 2 on a CPU; the paper batches 12
  / 8 with ``--batch paper``). A step is the depth forward, two pose forwards, the unsupervised
  loss with warping (``uncle_bench.ops.losses.unsupervised_loss``, the paper preset's
  ``loss.variant=official``), backward and Adam, on seeded random inputs
  (``bench/models.py``'s ``make_batch``). FLOPs of the whole step (forward and backward) from
  ``torch.utils.flop_counter.FlopCounterMode`` (conv and matmul; SciPy scaffolding is not counted).
* ``infer``: the depth forward per frame in eval mode without gradients (VOICED's scaffold cache
  cleared before each call, as for a new frame).
* ``fisher``: EWC's Fisher pass (``uncle_bench.ops.importance.compute_fisher``) of the ``quick``
  preset (scaffold-unet, synthetic NYUv2 twin, batch 8) over ``--fisher-samples`` samples, with
  the per-sample loop (the previous path for scaffold-unet) and vmap with recorded host values
  (the default now), interleaved; seconds per sample and the largest relative difference.
* ``eval``: ``uncle_bench.evaluation.errors.evaluate`` of scaffold-unet on the quick preset's
  evaluation frames (``--eval-samples``).
* ``quick``: a whole ``quick`` run (``--quick-strategies``, default ``finetune,ewc``), wall time,
  through ``uncle_bench.engine.runner.run_sequence`` (the twins must render on first use).

Every figure is the median over ``--repeats`` timed runs after ``--warmup`` untimed ones, in wall
seconds and in CPU seconds of this process (``time.process_time``, all threads; on a machine
shared with other jobs the CPU time is the steadier of the two). The load average is printed
with each section: compare figures only within one run of this script.

    python bench/perf.py                                   # all but the quick runs
    python bench/perf.py --sections step,infer --rows indoor,outdoor --models kbnet
    python bench/perf.py --sections step --rows indoor --models kbnet \
        --model-option fast_backward=true --model-option kbnet:fast_decoder=true
    python bench/perf.py --sections fisher --fisher-samples 64 --threads 2
    python bench/perf.py --sections quick --quick-strategies ewc
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run from a checkout

import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

SECTIONS = ("peak", "step", "infer", "fisher", "eval", "quick")
DEFAULT_SECTIONS = ("peak", "step", "infer", "fisher", "eval")


def _bench_models():
    spec = importlib.util.spec_from_file_location("_ub_bench_models", REPO / "bench" / "models.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure(fn: Callable[[], Any], repeats: int, warmup: int, device=torch.device("cpu")) -> dict:
    """Median / min wall seconds and median CPU seconds of ``fn()`` over ``repeats`` calls after
    ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    _sync(device)
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        _sync(device)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return {"median_s": statistics.median(walls), "min_s": min(walls),
            "cpu_median_s": statistics.median(cpus), "all_s": walls}


def flops(fn: Callable[[], Any]) -> float:
    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def peak_gflops(size: int, repeats: int, device: torch.device) -> tuple[float, float]:
    """fp32 GFLOP/s of a ``size`` x ``size`` matrix multiply (median): per wall second and per
    CPU second of this process."""
    a = torch.randn(size, size, device=device)
    b = torch.randn(size, size, device=device)
    m = measure(lambda: a @ b, repeats, 1, device)
    return 2 * size**3 / m["median_s"] / 1e9, 2 * size**3 / m["cpu_median_s"] / 1e9


def _share(r: dict, key: str) -> str:
    if f"{key}_share_of_peak" not in r:
        return "-"
    return f"{100 * r[f'{key}_share_of_peak']:.0f}/{100 * r[f'{key}_share_of_peak_cpu']:.0f}%"


def _load() -> str:
    return f"load average {os.getloadavg()[0]:.1f}"


# --------------------------------------------------------------------------------------------
# step / infer
# --------------------------------------------------------------------------------------------


def parse_model_options(items: list[str], models: list[str]) -> dict[str, dict]:
    """``["[MODEL:]KEY=VALUE", ...]`` -> ``{model: {KEY: value}}`` for each of ``models``
    (values read as YAML: ``true``, ``3``, ``[5, 7]``); without ``MODEL:`` an option goes to
    every model of ``--models`` (the model's options class rejects a key it does not know)."""
    import yaml

    options: dict[str, dict] = {m: {} for m in models}
    for item in items:
        target, colon, rest = item.partition(":")
        if not colon or "=" in target:
            target, rest = None, item
        key, sep, value = rest.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"--model-option {item!r}: expected [MODEL:]KEY=VALUE")
        if target is not None and target not in options:
            raise SystemExit(f"--model-option {item!r}: model {target!r} is not in --models {models}")
        for m in [target] if target is not None else models:
            options[m][key.strip()] = yaml.safe_load(value)
    return options


def _build(name: str, setting: str, options: dict | None = None):
    from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced
    from uncle_bench_plugins.models.scaffold_unet import build_scaffold_unet

    builders = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet,
                "scaffold-unet": build_scaffold_unet}
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return builders[name](setting, **(options or {}))


def bench_step_infer(name: str, row: str, batch: int, args, device, peak: tuple | None,
                     sections, options: dict | None = None) -> dict:
    from uncle_bench.ops.losses import LossWeights, unsupervised_loss

    bm = _bench_models()
    setting, height, width, _paper_batch, points = bm.ROWS[row]
    model = _build(name, setting, options).to(device)
    data = bm.make_batch(setting, height, width, batch, points, device, seed=0)
    out: dict[str, Any] = {"model": name, "row": row, "size": f"{height}x{width}", "batch": batch,
                           "options": dict(options or {})}
    if "step" in sections:
        model.train()
        opt = torch.optim.Adam([{"params": model.depth_parameters()},
                                {"params": model.pose_parameters()}], lr=1e-4)
        weights = LossWeights(variant="official")

        def step():
            opt.zero_grad(set_to_none=True)
            total, _, _ = unsupervised_loss(model, data, weights)
            total.backward()
            opt.step()

        m = measure(step, args.repeats, args.warmup, device)
        out["step"] = m

        def fwd_bwd():
            total, _, _ = unsupervised_loss(model, data, weights)
            total.backward()

        out["step_gflop"] = flops(fwd_bwd) / 1e9
        opt.zero_grad(set_to_none=True)
        out["step_gflops_per_s"] = out["step_gflop"] / m["median_s"]
        out["step_gflops_per_cpu_s"] = out["step_gflop"] / m["cpu_median_s"]
        if peak:
            out["step_share_of_peak"] = out["step_gflops_per_s"] / peak[0]
            out["step_share_of_peak_cpu"] = out["step_gflops_per_cpu_s"] / peak[1]
    if "infer" in sections:
        model.eval()

        def infer():
            if hasattr(model, "scaffolder"):
                model.scaffolder.clear()
            with torch.no_grad():
                model.forward_depth(data.image, data.sparse_depth, data.validity, data.intrinsics)

        m = measure(infer, args.repeats, args.warmup, device)
        out["infer_ms_per_frame"] = 1000 * m["median_s"] / batch
        out["infer"] = m
        with torch.no_grad():
            out["infer_gflop_per_frame"] = flops(infer) / 1e9 / batch
        out["infer_gflops_per_s"] = out["infer_gflop_per_frame"] * batch / m["median_s"]
        out["infer_gflops_per_cpu_s"] = out["infer_gflop_per_frame"] * batch / m["cpu_median_s"]
        if peak:
            out["infer_share_of_peak"] = out["infer_gflops_per_s"] / peak[0]
            out["infer_share_of_peak_cpu"] = out["infer_gflops_per_cpu_s"] / peak[1]
    return out


# --------------------------------------------------------------------------------------------
# fisher / eval / quick (the quick preset)
# --------------------------------------------------------------------------------------------


def _quick_run(strategy: str):
    """The README's quick job with ``strategy``: its configuration and the runner module."""
    from uncle_bench.engine import runner
    from uncle_bench.engine.config import build_config

    config = build_config(preset="quick", overrides={
        "model": "scaffold-unet", "sequence": "synthetic-nyu_v2-scannet-void",
        "strategy": {"name": strategy}, "seed": 0})
    return config, runner


def bench_fisher(args) -> dict:
    from uncle_bench.ops.importance import compute_fisher

    config, runner = _quick_run("ewc")
    workdir = tempfile.mkdtemp(prefix="uncle-bench-perf-")
    run = runner.setup(config, db_url=f"sqlite:///{workdir}/perf.sqlite", workdir=workdir)
    if args.threads:
        torch.set_num_threads(args.threads)
    ctx = runner.make_context(run, 1)
    g = torch.Generator().manual_seed(1)  # trained-like weights: the head starts at zero
    with torch.no_grad():
        for p in run.model.parameters():
            p.add_(0.02 * torch.randn(p.shape, generator=g))
    adapter, n = run.adapters[0], args.fisher_samples
    results: dict[str, list] = {"loop": [], "vmap": []}
    fishers: dict[str, dict] = {}
    for i in range(args.warmup + args.repeats):
        for backend in ("loop", "vmap"):
            w0, c0 = time.perf_counter(), time.process_time()
            fisher, info = compute_fisher(run.model, adapter, ctx, backend=backend, max_samples=n)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            assert info["backend"] == backend
            fishers[backend] = fisher
            if i >= args.warmup:
                results[backend].append((wall, cpu))
    rel = max(float(((fishers["vmap"][k] - fishers["loop"][k]).abs().max())
                    / (fishers["loop"][k].abs().max() + 1e-30)) for k in fishers["loop"])
    out = {"samples": n, "threads": torch.get_num_threads(), "max_rel_diff": rel,
           "train_samples_per_stage": adapter.num_train()}
    for backend, values in results.items():
        out[backend] = {"median_s": statistics.median(w for w, _ in values),
                        "cpu_median_s": statistics.median(c for _, c in values),
                        "s_per_sample": statistics.median(w for w, _ in values) / n,
                        "cpu_s_per_sample": statistics.median(c for _, c in values) / n}
    return out


def bench_eval(args) -> dict:
    from uncle_bench.evaluation.errors import evaluate

    config, runner = _quick_run("finetune")
    workdir = tempfile.mkdtemp(prefix="uncle-bench-perf-")
    run = runner.setup(config, db_url=f"sqlite:///{workdir}/perf.sqlite", workdir=workdir)
    if args.threads:
        torch.set_num_threads(args.threads)
    adapter = run.adapters[0]
    n = min(args.eval_samples, adapter.num_eval())

    class Subset:  # the first n evaluation frames of the adapter
        def __init__(self, inner):
            self._inner = inner

        def __getattr__(self, name):
            return getattr(self._inner, name)

        def num_eval(self):
            return n

        def iter_eval(self):
            for i in range(n):
                yield self._inner.eval_sample(i)

    m = measure(lambda: evaluate(run.model, Subset(adapter), batch_size=config.eval.batch_size),
                args.repeats, args.warmup)
    return {"samples": n, "threads": torch.get_num_threads(), **m,
            "ms_per_frame": 1000 * m["median_s"] / n}


def bench_quick(args) -> dict:
    from uncle_bench.engine.runner import run_sequence

    out = {}
    for strategy in args.quick_strategies.split(","):
        config, _ = _quick_run(strategy.strip())
        workdir = tempfile.mkdtemp(prefix="uncle-bench-perf-")
        w0, c0 = time.perf_counter(), time.process_time()
        run_sequence(config, db_url=f"sqlite:///{workdir}/perf.sqlite", workdir=workdir)
        out[strategy] = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
                         "threads": torch.get_num_threads()}
        print(f"  quick {strategy}: {out[strategy]['wall_s']:.1f} s wall, "
              f"{out[strategy]['cpu_s']:.1f} CPU-s ({_load()})", flush=True)
    return out


# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sections", default=",".join(DEFAULT_SECTIONS), help=f"comma list of {SECTIONS}")
    ap.add_argument("--models", default="voiced,fusionnet,kbnet,scaffold-unet")
    ap.add_argument("--rows", default="synthetic,indoor,outdoor")
    ap.add_argument("--batch", default=None, help="batch of the paper-crop rows: N or 'paper' "
                    "(default: paper on CUDA, 2 on a CPU)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    ap.add_argument("--peak-size", type=int, default=2048)
    ap.add_argument("--fisher-samples", type=int, default=32)
    ap.add_argument("--eval-samples", type=int, default=32)
    ap.add_argument("--quick-strategies", default="finetune,ewc")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--model-option", action="append", default=[], metavar="[MODEL:]KEY=VALUE",
                    help="a model option for the step/infer rows (repeatable; YAML value), for "
                    "every model of --models or only MODEL's, e.g. kbnet:fast_backward=true")
    args = ap.parse_args(argv)

    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        raise SystemExit(f"unknown sections {bad}; known: {SECTIONS}")
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    model_options = parse_model_options(args.model_option, models)
    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"device {device}, torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"repeats {args.repeats} after {args.warmup} warm-up, {_load()}"
          + (f", model options {model_options}" if args.model_option else ""), flush=True)
    results: dict[str, Any] = {"device": str(device), "threads": torch.get_num_threads()}
    peak = None
    if "peak" in sections:
        peak = peak_gflops(args.peak_size, max(3, args.repeats), device)
        results["peak_gflops_per_s"], results["peak_gflops_per_cpu_s"] = peak
        print(f"peak: {peak[0]:.1f} GFLOP/s wall, {peak[1]:.1f} GFLOP per CPU-s "
              f"({args.peak_size}^2 fp32 matmul, {_load()})", flush=True)
    if "step" in sections or "infer" in sections:
        bm = _bench_models()
        results["models"] = []
        print("%peak: GFLOP/s of the step (or inference) over the matmul peak, per wall second "
              "and per CPU second ('wall/cpu')")
        print(f"{'model':<14}{'row':<18}{'size':>9}{'b':>3}{'step s':>9}{'CPU-s':>8}{'GFLOP':>9}"
              f"{'%peak':>12}{'infer ms/f':>11}{'%peak':>12}")
        for row in [r.strip() for r in args.rows.split(",") if r.strip()]:
            if row not in bm.ROWS:
                raise SystemExit(f"unknown row {row!r}; known: {sorted(bm.ROWS)}")
            paper_batch = bm.ROWS[row][3]
            if row in bm.PAPER_ROWS:
                if args.batch == "paper" or (args.batch is None and device.type == "cuda"):
                    batch = paper_batch
                else:
                    batch = int(args.batch or 2)
            else:
                batch = paper_batch
            for name in models:
                r = bench_step_infer(name, row, batch, args, device, peak, sections,
                                     model_options[name])
                results["models"].append(r)
                st = r.get("step", {})
                print(f"{name:<14}{row:<18}{r['size']:>9}{batch:>3}"
                      f"{st.get('median_s', float('nan')):>9.3f}{st.get('cpu_median_s', float('nan')):>8.2f}"
                      f"{r.get('step_gflop', float('nan')):>9.1f}"
                      f"{_share(r, 'step'):>12}{r.get('infer_ms_per_frame', float('nan')):>11.1f}"
                      f"{_share(r, 'infer'):>12}   ({_load()})",
                      flush=True)
    if "fisher" in sections:
        r = bench_fisher(args)
        results["fisher"] = r
        print(f"fisher (quick preset, scaffold-unet, {r['samples']} of {r['train_samples_per_stage']} "
              f"samples, {r['threads']} threads): loop {r['loop']['median_s']:.2f} s "
              f"({r['loop']['cpu_median_s']:.2f} CPU-s), vmap {r['vmap']['median_s']:.2f} s "
              f"({r['vmap']['cpu_median_s']:.2f} CPU-s); per sample {1000 * r['loop']['s_per_sample']:.1f}"
              f" -> {1000 * r['vmap']['s_per_sample']:.1f} ms; max rel diff {r['max_rel_diff']:.1e} "
              f"({_load()})", flush=True)
    if "eval" in sections:
        r = bench_eval(args)
        results["eval"] = r
        print(f"eval (quick preset, scaffold-unet, {r['samples']} frames, {r['threads']} threads): "
              f"{r['median_s']:.2f} s ({r['cpu_median_s']:.2f} CPU-s), {r['ms_per_frame']:.1f} ms/frame "
              f"({_load()})", flush=True)
    if "quick" in sections:
        results["quick"] = bench_quick(args)
    if args.json:
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
