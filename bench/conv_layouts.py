"""Per-shape timings of VOICED's convolutions in NCHW and channels-last (oneDNN, CPU).

For each distinct convolution of a VOICED training step at the paper's indoor crop (416 x 512,
batch 2; the depth network's and the pose network's), times in isolation, in ms (minimum over
``--repeats`` after a warm-up):

* ``fwd``: the forward, NCHW against channels-last;
* ``dx``: the input gradient: the stock NCHW kernel, our NCHW fast input gradient
  (:mod:`uncle_bench_plugins.models.kernels`, 3 x 3 only) and the stock channels-last kernel;
* ``dw``: the weight gradient, NCHW against channels-last, and the cost of converting both
  operands from channels-last to NCHW;
* ``rule``: which layout :func:`~uncle_bench_plugins.models.kernels._nchw_weight_grad_pays`
  picks for the weight gradient.

This is the measurement behind VOICED's channels-last fast path
(``docs/design/fast-paths.md``)::

    python bench/conv_layouts.py [--repeats 3] [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uncle_bench_plugins.models.kernels import (  # noqa: E402
    _nchw_weight_grad_pays,
    _stride1_conv3x3_input_grad,
    _stride2_conv3x3_input_grad,
)

#: (input shape, weight shape, stride, padding): VOICED's distinct convolutions at 416 x 512, b2
SHAPES = [
    # image encoder (VGG11)
    ((2, 3, 416, 512), (48, 3, 5, 5), 2, 2),
    ((2, 48, 208, 256), (96, 48, 3, 3), 2, 1),
    ((2, 96, 104, 128), (192, 96, 3, 3), 1, 1),
    ((2, 192, 104, 128), (192, 192, 3, 3), 2, 1),
    ((2, 192, 52, 64), (384, 192, 3, 3), 1, 1),
    ((2, 384, 52, 64), (384, 384, 3, 3), 2, 1),
    ((2, 384, 26, 32), (384, 384, 3, 3), 1, 1),
    # depth encoder
    ((2, 2, 416, 512), (16, 2, 5, 5), 2, 2),
    ((2, 16, 208, 256), (32, 16, 3, 3), 2, 1),
    ((2, 32, 104, 128), (64, 32, 3, 3), 1, 1),
    ((2, 64, 104, 128), (64, 64, 3, 3), 2, 1),
    ((2, 64, 52, 64), (128, 64, 3, 3), 1, 1),
    ((2, 128, 52, 64), (128, 128, 3, 3), 2, 1),
    # decoder (the up-sampling convolutions as their low-resolution 2 x 2 parity form)
    ((2, 512, 13, 16), (1024, 512, 2, 2), 1, 1),
    ((2, 768, 26, 32), (256, 768, 3, 3), 1, 1),
    ((2, 384, 52, 64), (128, 384, 3, 3), 1, 1),
    ((2, 128, 104, 128), (256, 128, 2, 2), 1, 1),
    ((2, 256, 104, 128), (128, 256, 3, 3), 1, 1),
    ((2, 128, 208, 256), (64, 128, 3, 3), 1, 1),
    ((2, 64, 208, 256), (1, 64, 3, 3), 1, 1),
    # pose network (four calls per step)
    ((2, 6, 416, 512), (16, 6, 7, 7), 2, 3),
    ((2, 16, 208, 256), (32, 16, 5, 5), 2, 2),
    ((2, 32, 104, 128), (64, 32, 3, 3), 2, 1),
]


def _best(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000.0 * min(times)


def measure(shape, weight_shape, stride, padding, repeats: int) -> dict:
    cl = torch.channels_last
    x = torch.randn(shape)
    weight = torch.randn(weight_shape) * 0.01
    grad = torch.randn_like(F.conv2d(x, weight, stride=stride, padding=padding))
    x_cl, grad_cl = x.contiguous(memory_format=cl), grad.contiguous(memory_format=cl)
    args = ([stride] * 2, [padding] * 2, [1, 1], False, [0, 0], 1)
    backward = torch.ops.aten.convolution_backward

    def dx(g, a):
        return lambda: backward(g, a, weight, None, *args, [True, False, False])

    def dw(g, a):
        return lambda: backward(g, a, weight, None, *args, [False, True, False])

    row = {
        "input": list(shape), "weight": list(weight_shape), "stride": stride,
        "fwd_nchw": _best(lambda: F.conv2d(x, weight, stride=stride, padding=padding), repeats),
        "fwd_cl": _best(lambda: F.conv2d(x_cl, weight, stride=stride, padding=padding), repeats),
        "dx_nchw": _best(dx(grad, x), repeats),
        "dx_cl": _best(dx(grad_cl, x_cl), repeats),
        "dw_nchw": _best(dw(grad, x), repeats),
        "dw_cl": _best(dw(grad_cl, x_cl), repeats),
        "to_nchw": _best(lambda: (x_cl.contiguous(), grad_cl.contiguous()), repeats),
        "rule": "nchw" if _nchw_weight_grad_pays(x_cl, grad_cl, weight) else "cl",
    }
    if weight_shape[-1] == 3 and padding == 1:
        def ours():
            if stride == 1:
                return _stride1_conv3x3_input_grad(grad, weight)
            return _stride2_conv3x3_input_grad(grad, weight, x.shape)

        assert ours().shape == x.shape
        row["dx_ours_nchw"] = _best(ours, repeats)
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"threads {args.threads}, repeats {args.repeats}, load average "
          f"{os.getloadavg()[0]:.1f}; ms (minimum)")
    columns = ["fwd_nchw", "fwd_cl", "dx_nchw", "dx_ours_nchw", "dx_cl", "dw_nchw", "dw_cl",
               "to_nchw"]
    print("| input | weight | s | " + " | ".join(columns) + " | dw rule |")
    print("|---|---|---:|" + "---:|" * len(columns) + "---|")
    rows, totals = [], dict.fromkeys(columns, 0.0)
    for shape, weight_shape, stride, padding in SHAPES:
        row = measure(shape, weight_shape, stride, padding, args.repeats)
        rows.append(row)
        cells = []
        for c in columns:
            if c in row:
                totals[c] += row[c]
                cells.append(f"{row[c]:.1f}")
            else:
                cells.append("–")
        print(f"| {'x'.join(map(str, shape))} | {'x'.join(map(str, weight_shape))} | {stride} | "
              + " | ".join(cells) + f" | {row['rule']} |", flush=True)
    print("| total | | | " + " | ".join(f"{totals[c]:.1f}" for c in columns) + " | |")
    if args.json:
        args.json.write_text(json.dumps({"threads": args.threads, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
