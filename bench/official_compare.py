"""Side by side with the official implementation: training step and inference per model.

The official code (``alexklwong/continual-depth-completion``) is *not* part of uncle-bench and is
never committed; this script runs it from a folder outside the repository::

    # a bare git directory of the official repository (e.g. the `fetch` tool's mirror, or
    # `git clone --bare https://github.com/alexklwong/continual-depth-completion`)
    python bench/official_compare.py --extract-from /path/to/continual-depth-completion.git \\
        --official /tmp/official
    python bench/official_compare.py --official /tmp/official [--rows kbnet-indoor,voiced-outdoor]
        [--batch 2] [--repeats 3] [--warmup 1] [--threads 1] [--json out.json]
        [--ours-option 'paths={train: exact}']   # model options of our side (YAML values)

Each row runs in its own process (the official modules of the three models share top-level names
such as ``posenet_model``), which builds the official per-model wrapper
(``depth_completion/src/<model>_models.py``: ``VOICEDModel``, ``FusionNetModel`` with
``spatial_pyramid_pool``, ``KBNetModel`` with the indoor (``void``) or outdoor (``kitti``) pool
sizes) and our model at the same setting, feeds both the same seeded random inputs
(``bench/models.py``'s ``make_batch``: images in [0, 255] for the official code, [0, 1] for ours)
and *interleaves* them: after ``--warmup`` steps of each, ``--repeats`` rounds of one official
step then one of ours, so a change of machine load hits both sides alike.

One step: depth forward (``return_all_outputs=True`` on the official side; VOICED's scaffold cache
is cleared before each of our steps and inferences, so both sides scaffold every time, as for a
new batch), two pose forwards, the unsupervised loss with the CL scripts' weights (w_color 0.15, w_structure 0.95, w_sparse 2.0,
w_smooth 2.0; ours: ``loss.variant=official``, the paper preset's), backward, Adam (the official
code's two optimisers, our one over both networks). Inference: eval mode, no gradients, the
depth forward on the batch, per frame. Reported: median and minimum wall seconds, and CPU
seconds (``time.process_time``; on a shared machine the CPU time is the steadier figure).
``--flops`` also counts each side's FLOPs of one training step (``FlopCounterMode``: convolutions
and matrix products, forward and backward; SciPy scaffolding is not counted), the floor a
convolution-bound step cannot go under at equal kernel speed.

Our side runs with the models' default paths (``paths`` option, ``plugins/models/settings.py``):
its training steps on the fast kernels, its inference on the exact path (the official function
bit for bit); ``--ours-option 'paths={train: exact}'`` times the exact path in training too.
Each result records the paths our model used (``ours_paths``).

The official modules import ``torchvision``, ``matplotlib`` and ``PIL`` only for logging
summaries and data loading; the worker registers inert stand-ins for them so the model code runs
without those packages (a stand-in raises if it is ever called).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROWS = {
    # row: (model, setting, height, width, points)
    "voiced-indoor": ("voiced", "indoor", 416, 512, 1500),
    "voiced-outdoor": ("voiced", "outdoor", 320, 768, 12000),
    "fusionnet-indoor": ("fusionnet", "indoor", 416, 576, 1500),
    "fusionnet-outdoor": ("fusionnet", "outdoor", 320, 768, 12000),
    "kbnet-indoor": ("kbnet", "indoor", 416, 512, 1500),
    "kbnet-outdoor": ("kbnet", "outdoor", 320, 768, 12000),
    # the synthetic-twin size (indoor setting)
    "voiced-synthetic": ("voiced", "indoor", 48, 64, 150),
    "fusionnet-synthetic": ("fusionnet", "indoor", 48, 64, 150),
    "kbnet-synthetic": ("kbnet", "indoor", 48, 64, 150),
}
DEFAULT_ROWS = [r for r in ROWS if not r.endswith("synthetic")]
W_LOSSES = {"w_color": 0.15, "w_structure": 0.95, "w_sparse_depth": 2.0, "w_smoothness": 2.0}
#: the folders of the official repository a comparison needs
OFFICIAL_PATHS = [
    "depth_completion/src",
    "utils/src",
    "external_src/__init__.py",
    "external_src/depth_completion/__init__.py",
    "external_src/depth_completion/kbnet/__init__.py",
    "external_src/depth_completion/kbnet/src",
    "external_src/depth_completion/scaffnet/src",
    "external_src/depth_completion/voiced/src",
]
_STUBBED = ["torchvision", "torchvision.utils", "matplotlib", "matplotlib.pyplot", "PIL",
            "PIL.Image", "torch.utils.tensorboard"]


def extract(git_dir: Path, dest: Path) -> None:
    """``git archive HEAD`` of :data:`OFFICIAL_PATHS` from a (bare) git directory into ``dest``."""
    if (REPO in dest.resolve().parents) or dest.resolve() == REPO:
        raise SystemExit(f"--official {dest} is inside the repository; use a folder outside it")
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "--git-dir", str(git_dir), "archive", "HEAD", *OFFICIAL_PATHS],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    head = subprocess.run(["git", "--git-dir", str(git_dir), "rev-parse", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()
    (dest / "OFFICIAL_COMMIT").write_text(head + "\n")


class _Stub(types.ModuleType):
    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return _Stub(f"{self.__name__}.{name}")

    def __call__(self, *args, **kwargs):
        raise RuntimeError(f"{self.__name__} is a stand-in of bench/official_compare.py")


def _load_bench_models():
    spec = importlib.util.spec_from_file_location("_ub_bench_models", REPO / "bench" / "models.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _official_model(official: Path, model: str, setting: str, lo: float, hi: float):
    import torch

    for name in _STUBBED:
        sys.modules.setdefault(name, _Stub(name))
    os.chdir(official)  # the official modules put relative 'external_src/...' folders on sys.path
    sys.path.insert(0, str(official / "depth_completion" / "src"))
    dataset = "void" if setting == "indoor" else "kitti"
    cpu = torch.device("cpu")
    if model == "voiced":
        return importlib.import_module("voiced_models").VOICEDModel(
            network_modules=["depth", "pose"], min_predict_depth=lo, max_predict_depth=hi, device=cpu)
    if model == "fusionnet":
        return importlib.import_module("fusionnet_models").FusionNetModel(
            dataset_name=dataset, network_modules=["depth", "pose", "spatial_pyramid_pool"],
            min_predict_depth=lo, max_predict_depth=hi, device=cpu)
    return importlib.import_module("kbnet_models").KBNetModel(
        dataset_name=dataset, network_modules=["depth", "pose"], min_predict_depth=lo,
        max_predict_depth=hi, device=cpu)


def parse_ours_options(items: list[str]) -> dict:
    """``["KEY=VALUE", ...]`` -> ``{KEY: value}`` (values read as YAML: ``true``, ``3``, ``[5, 7]``)."""
    import yaml

    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"--ours-option {item!r}: expected KEY=VALUE")
        options[key.strip()] = yaml.safe_load(value)
    return options


def worker(row: str, official: Path, batch: int, repeats: int, warmup: int,
           ours_options: dict | None = None, flops: bool = False) -> dict:
    import torch

    from uncle_bench.ops.losses import LossWeights, unsupervised_loss
    from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced

    bm = _load_bench_models()
    model_name, setting, height, width, points = ROWS[row]
    builders = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours = builders[model_name](setting, **(ours_options or {}))
    torch.manual_seed(0)
    theirs = _official_model(official, model_name, setting, ours.min_depth, ours.max_depth)

    data = bm.make_batch(setting, height, width, batch, points, torch.device("cpu"), seed=0)
    img, prev, nxt = (t * 255.0 for t in (data.image, data.prev, data.next))
    ones = [torch.ones_like(data.sparse_depth)]

    opt_ours = torch.optim.Adam([{"params": ours.depth_parameters()},
                                 {"params": ours.pose_parameters()}], lr=1e-4)
    opt_depth = torch.optim.Adam(theirs.parameters_depth(), lr=1e-4)
    opt_pose = torch.optim.Adam(theirs.parameters_pose(), lr=1e-4)
    weights = LossWeights(**W_LOSSES, variant="official")

    def step_ours():
        if hasattr(ours, "scaffolder"):
            ours.scaffolder.clear()  # the official code scaffolds every step: so do we
        opt_ours.zero_grad(set_to_none=True)
        total, _, _ = unsupervised_loss(ours, data, weights)
        total.backward()
        opt_ours.step()

    def step_theirs():
        out = theirs.forward_depth(img, data.sparse_depth, data.validity, data.intrinsics,
                                   return_all_outputs=True)
        p1 = theirs.forward_pose(img, prev)
        p2 = theirs.forward_pose(img, nxt)
        loss, _ = theirs.compute_loss(image0=img, image1=prev, image2=nxt, output_depth0=out,
                                      sparse_depth0=data.sparse_depth,
                                      validity_map_depth0=data.validity, validity_map_image0=ones,
                                      intrinsics=data.intrinsics, pose0to1=p1, pose0to2=p2,
                                      w_losses=dict(W_LOSSES))
        opt_depth.zero_grad()
        opt_pose.zero_grad()
        loss.backward()
        opt_depth.step()
        opt_pose.step()

    def infer_ours():
        if hasattr(ours, "scaffolder"):
            ours.scaffolder.clear()  # a new frame every call, as at evaluation
        with torch.no_grad():
            ours.forward_depth(data.image, data.sparse_depth, data.validity, data.intrinsics)

    def infer_theirs():
        with torch.no_grad():
            theirs.forward_depth(img, data.sparse_depth, data.validity, data.intrinsics)

    def timed(fn):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        return time.perf_counter() - w0, time.process_time() - c0

    result = {"row": row, "model": model_name, "setting": setting, "size": f"{height}x{width}",
              "batch": batch, "threads": torch.get_num_threads(), "repeats": repeats,
              "warmup": warmup, "ours_options": dict(ours_options or {}),
              "ours_paths": ours.options.paths.model_dump()}
    if flops:  # one untimed training step of each side under torch's FLOP counter
        from torch.utils.flop_counter import FlopCounterMode

        theirs.train()
        ours.train()
        for side, fn in (("official", step_theirs), ("ours", step_ours)):
            with FlopCounterMode(display=False) as counter:
                fn()
            result[f"{side}_step_gflop"] = counter.get_total_flops() / 1e9
    for phase, pair in (("step", (step_theirs, step_ours)), ("infer", (infer_theirs, infer_ours))):
        if phase == "step":
            theirs.train()
            ours.train()
        else:
            theirs.eval()
            ours.eval()
        for _ in range(warmup):
            for fn in pair:
                fn()
        samples = {"official": [], "ours": []}
        for _ in range(repeats):
            for side, fn in zip(("official", "ours"), pair):
                samples[side].append(timed(fn))
        for side, values in samples.items():
            scale = 1.0 if phase == "step" else 1000.0 / batch  # inference: ms per frame
            walls = [w * scale for w, _ in values]
            cpus = [c * scale for _, c in values]
            result[f"{side}_{phase}_median"] = statistics.median(walls)
            result[f"{side}_{phase}_min"] = min(walls)
            result[f"{side}_{phase}_cpu_median"] = statistics.median(cpus)
            result[f"{side}_{phase}_all"] = walls
    return result


def format_table(results: list[dict]) -> str:
    """The Markdown table of ``results`` (one row per worker result)."""
    head = ("| model | setting | size, batch | official step s | ours step s | ratio | "
            "official infer ms | ours infer ms | ratio | step CPU-s official / ours | "
            "infer CPU-ms official / ours |")
    lines = [head, "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        options = ", ".join(f"{k}={v}" for k, v in r.get("ours_options", {}).items())
        model = f"{r['model']} ({options})" if options else r["model"]
        s_ratio = r["ours_step_median"] / r["official_step_median"]
        i_ratio = r["ours_infer_median"] / r["official_infer_median"]
        lines.append(
            f"| {model} | {r['setting']} | {r['size']} b{r['batch']} | "
            f"{r['official_step_median']:.2f} | {r['ours_step_median']:.2f} | {s_ratio:.2f} | "
            f"{r['official_infer_median']:.0f} | {r['ours_infer_median']:.0f} | {i_ratio:.2f} | "
            f"{r['official_step_cpu_median']:.2f} / {r['ours_step_cpu_median']:.2f} | "
            f"{r['official_infer_cpu_median']:.0f} / {r['ours_infer_cpu_median']:.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--official", type=Path, default=Path("/tmp/official"),
                    help="folder holding the official code (outside the repository)")
    ap.add_argument("--extract-from", type=Path, default=None, metavar="GIT_DIR",
                    help="first extract the official code from this (bare) git directory")
    ap.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma list of {list(ROWS)}")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--ours-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a model option of our side (repeatable), e.g. fast_backward=true")
    ap.add_argument("--flops", action="store_true",
                    help="also count each side's FLOPs of one training step (FlopCounterMode)")
    ap.add_argument("--table-from", type=Path, default=None, metavar="JSON",
                    help="print the table of earlier --json files (comma list) and exit")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.table_from is not None:
        results = [r for p in str(args.table_from).split(",") for r in json.loads(Path(p).read_text())]
        print(format_table(results))
        return 0
    if args.worker:
        import torch

        torch.set_num_threads(args.threads)
        print(json.dumps(worker(args.worker, args.official.resolve(), args.batch, args.repeats,
                                args.warmup, parse_ours_options(args.ours_option),
                                flops=args.flops)))
        return 0
    if args.extract_from is not None:
        extract(args.extract_from, args.official)
    if not (args.official / "depth_completion" / "src" / "kbnet_models.py").is_file():
        raise SystemExit(f"{args.official}: no official code there (depth_completion/src/"
                         "kbnet_models.py missing); pass --extract-from GIT_DIR")
    parse_ours_options(args.ours_option)  # a malformed KEY=VALUE fails here, before any row
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise SystemExit(f"unknown rows {unknown}; known: {list(ROWS)}")
    commit = (args.official / "OFFICIAL_COMMIT")
    print(f"official code: {args.official} ({commit.read_text().strip() if commit.exists() else '?'})"
          f", batch {args.batch}, threads {args.threads}, warm-up {args.warmup}, "
          f"repeats {args.repeats} (interleaved), load average {os.getloadavg()[0]:.1f}"
          + (f", ours with {args.ours_option}" if args.ours_option else ""), flush=True)
    results = []
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    for row in rows:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", row, "--official",
               str(args.official.resolve()), "--batch", str(args.batch), "--repeats",
               str(args.repeats), "--warmup", str(args.warmup), "--threads", str(args.threads)]
        cmd += [f"--ours-option={item}" for item in args.ours_option]
        cmd += ["--flops"] if args.flops else []
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            print(f"{row}: failed\n{proc.stderr[-3000:]}", file=sys.stderr)
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        results.append(r)
        print(f"{row}: step {r['official_step_median']:.2f} / {r['ours_step_median']:.2f} s, "
              f"infer {r['official_infer_median']:.0f} / {r['ours_infer_median']:.0f} ms "
              f"(official / ours; load {os.getloadavg()[0]:.1f})"
              + (f"; step GFLOP {r['official_step_gflop']:.1f} / {r['ours_step_gflop']:.1f}"
                 if "ours_step_gflop" in r else ""), flush=True)
    print()
    print(format_table(results))
    print("(median of wall seconds per step and ms per frame; CPU: median CPU time of this process)")
    if args.json:
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        os.replace(tmp, args.json)
    return 0 if len(results) == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
