"""The six built-in strategies (finetune + the paper's five) on one sequence with one model.

For each strategy and seed, one run of the preset (``quick`` by default: 300 steps per stage on
384 training triplets per twin) through :func:`uncle_bench.engine.runner.run_sequence`; then the table of
Average Forgetting (%), Average Performance and SPTO (``uncle_bench.evaluation.cl_metrics.summarize`` on the
stage rows ``RunResult.matrices[metric][1:]``) for MAE, RMSE (mm) and iMAE, iRMSE (1/km), the mean
over seeds (``± std`` with several seeds). Usage::

    python bench/strategies.py [--preset quick] [--model scaffold-unet]
        [--sequence synthetic-nyu_v2-scannet-void] [--seeds 0 1 2]
        [--strategies finetune ewc ...] [--workdir DIR] [--set KEY=VALUE ...] [--progress]

Results go to ``DIR/strategies.sqlite`` (``uncle-bench`` can read them back); ``DIR`` defaults to
a fresh temporary folder. Lower is better for every number except that a negative forgetting
means the earlier datasets got *better*.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from uncle_bench.engine.config import build_config  # noqa: E402
from uncle_bench.engine.runner import run_sequence  # noqa: E402
from uncle_bench.evaluation.aggregate import aggregate_seeds  # noqa: E402
from uncle_bench.evaluation.cl_metrics import summarize  # noqa: E402
from uncle_bench.evaluation.specs import METRIC_SPECS  # noqa: E402

STRATEGIES = ["finetune", "ewc", "lwf", "replay", "cmp", "ancl"]
METRICS = [(m.name, f"{m.label} {m.unit}") for m in METRIC_SPECS]
COLUMNS = [("average_forgetting_pct", "AF %"), ("average_performance", "AP"), ("spto", "SPTO")]


def _cell(values: list[float]) -> str:
    return aggregate_seeds(values).format(".2f")


def format_table(summaries: dict[str, list[dict[str, dict[str, float]]]]) -> str:
    """``summaries[strategy] = [summary per seed]``, a summary being metric -> CL metric -> value."""
    head = ["strategy"] + [f"{m} {c}" for _, m in METRICS for _, c in COLUMNS]
    rows = [head]
    for strategy, per_seed in summaries.items():
        row = [strategy]
        for metric, _ in METRICS:
            for key, _ in COLUMNS:
                row.append(_cell([s[metric][key] for s in per_seed]))
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", help="configuration preset (default: quick)")
    ap.add_argument("--model", default="scaffold-unet")
    ap.add_argument("--sequence", default="synthetic-nyu_v2-scannet-void")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--strategies", nargs="+", default=STRATEGIES, choices=None)
    ap.add_argument("--workdir", default=None, help="where runs and the database go (default: a temp dir)")
    ap.add_argument("--set", dest="set_items", action="append", default=[], metavar="KEY=VALUE",
                    help="extra configuration override, e.g. --set train.batch_size=4 (repeatable)")
    ap.add_argument("--progress", action="store_true", help="show progress bars")
    args = ap.parse_args(argv)

    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="uncle-bench-strategies-"))
    workdir.mkdir(parents=True, exist_ok=True)
    db = str(workdir / "strategies.sqlite")
    progress = None
    if args.progress:
        from tqdm import tqdm

        progress = lambda it=None, **kw: tqdm(it, leave=False, dynamic_ncols=True, **kw)  # noqa: E731

    print(f"preset {args.preset}, model {args.model}, sequence {args.sequence}, seeds {args.seeds}")
    print(f"results in {db}")
    summaries: dict[str, list[dict[str, dict[str, float]]]] = {}
    for seed in args.seeds:  # seed-major: an interrupted bench still has whole seeds
        for strategy in args.strategies:
            config = build_config(
                preset=args.preset,
                overrides={
                    "model": args.model,
                    "sequence": args.sequence,
                    "strategy": {"name": strategy},
                    "seed": seed,
                },
                set_items=args.set_items,
            )
            t0 = time.perf_counter()
            result = run_sequence(config, db_url=db, workdir=workdir, progress=progress)
            summary = {m: summarize(result.matrices[m][1:]) for m, _ in METRICS}
            summaries.setdefault(strategy, []).append(summary)
            mae = summary["mae"]
            print(
                f"  {strategy:8s} seed {seed}: {time.perf_counter() - t0:6.1f} s  "
                f"MAE AF {mae['average_forgetting_pct']:.2f} %  AP {mae['average_performance']:.2f} mm  "
                f"SPTO {mae['spto']:.2f} mm  (run {result.run_id})",
                flush=True,
            )
    print()
    print(format_table(summaries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
