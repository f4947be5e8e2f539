"""Transcribe the UnCLe paper's results tables into ``leaderboard/reported/uncle_paper.json``.

    .venv/bin/python scripts/transcribe_paper.py                 # write the shipped file
    .venv/bin/python scripts/transcribe_paper.py --check         # exit 1 if it differs
    .venv/bin/python scripts/transcribe_paper.py --tex PATH --out PATH

Reads every ``table``/``table*`` of the .tex whose ``tabular`` has the column groups Average
Forgetting, Average Performance and SPTO: the caption names the datasets ("trained on NYUv2 and
continually trained on ScanNet, then VOID"), which give the harness sequence; ``\\multirow``
names the model, the second cell the method, the next twelve cells the numbers, in the order of
the two header rows. Any cell it cannot read, any name it does not know and any sequence the
harness does not register stops it with the table label and row. The file it writes is the
committed artifact; :mod:`uncle_bench.reporting.reported` reads and validates it.

A cell that contradicts a mathematical bound gets a ``note`` (kept as printed): the per-image
RMSE is at least the per-image MAE (iRMSE at least iMAE), so the Average Performance and the
SPTO of RMSE are at least those of MAE for the same row.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from uncle_bench.core.atomic import atomic_write_bytes
from uncle_bench.core.loader import get_registry
from uncle_bench.evaluation.cl_metrics import CL_METRICS
from uncle_bench.evaluation.specs import METRIC_SPECS, UNITS

ROOT = Path(__file__).resolve().parents[1]
TEX = ROOT.parent / "shared" / "paper" / "uncle_paper.tex"
OUT = ROOT / "leaderboard" / "reported" / "uncle_paper.json"

SOURCE = {
    "id": "uncle_paper",
    "title": "UnCLe: Benchmarking Unsupervised Continual Learning for Depth Completion",
    "file": "uncle_paper.tex",
    "note": ("header_units: the unit each column group's header prints; unit: the value's own "
             "unit. The headers print (mm) over the iMAE and iRMSE columns too, whose values are "
             "in 1/km as the official evaluation computes them."),
}
MODELS = {"VOICED": "voiced", "FusionNet": "fusionnet", "KBNet": "kbnet"}
METHODS = {"Finetuned": "finetune", "EWC": "ewc", "LwF": "lwf", "Replay": "replay",
           "ANCL": "ancl", "CMP": "cmp"}
DATASETS = {"NYUv2": "nyu_v2", "ScanNet": "scannet", "VOID": "void", "KITTI": "kitti",
            "Waymo": "waymo", "VKITTI": "vkitti"}
GROUPS = {"Average Forgetting": CL_METRICS[0], "Average Performance": CL_METRICS[1],
          "SPTO": CL_METRICS[2]}
METRIC_BY_LABEL = {m.label: m.name for m in METRIC_SPECS}
LABELS = {m.name: m.label for m in METRIC_SPECS}
NUMBER = re.compile(r"-?\d+(?:\.\d+)?")
BOUNDS = (("rmse", "mae"), ("irmse", "imae"))


class TranscriptionError(ValueError):
    pass


def _braced(text: str, start: int) -> tuple[str, int]:
    """The content of the brace group that opens at ``text[start]`` and the index after it."""
    if text[start] != "{":
        raise TranscriptionError(f"expected '{{' at offset {start}")
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "{" and text[i - 1] != "\\":
            depth += 1
        elif text[i] == "}" and text[i - 1] != "\\":
            depth -= 1
            if depth == 0:
                return text[start + 1:i], i + 1
    raise TranscriptionError(f"unbalanced braces from offset {start}")


def _uncomment(text: str) -> str:
    return re.sub(r"(?<!\\)%[^\n]*", "", text)


def _plain(latex: str) -> str:
    """Caption text without markup: ``\\textbf{a} b`` -> ``a b``."""
    text = re.sub(r"\\[a-zA-Z]+\*?\{([^{}]*)\}", r"\1", latex)
    return " ".join(text.replace("\\%", "%").split())


def _sequence(label: str, caption: str, registry) -> str:
    found = re.search(r"trained on (\w+) and continually trained on (\w+), then (\w+)", caption)
    if not found:
        raise TranscriptionError(f"{label}: the caption names no dataset order: {caption!r}")
    try:
        datasets = [DATASETS[name] for name in found.groups()]
    except KeyError as exc:
        raise TranscriptionError(f"{label}: unknown dataset {exc.args[0]!r} in the caption") from None
    name = "-".join(datasets)
    if registry.sequence(name) != datasets:
        raise TranscriptionError(f"{label}: sequence {name!r} is not {datasets} in the harness")
    return name


def _header(label: str, rows: list[str]) -> tuple[list[str], dict[str, str], list[str]]:
    """The group of each number column, the unit printed with each group, the metric of each."""
    groups, units = [], {}
    for cell in rows[0].split("&")[2:]:
        found = re.search(r"\\multicolumn\{(\d+)\}\{[^}]*\}\{([^}]*?)\s*\(([^)]*)\)", cell)
        if not found:
            raise TranscriptionError(f"{label}: unreadable column group {cell.strip()!r}")
        count, title, unit = int(found[1]), found[2].strip(), found[3].replace("\\%", "%")
        if title not in GROUPS:
            raise TranscriptionError(f"{label}: unknown column group {title!r}")
        groups += [GROUPS[title]] * count
        units[GROUPS[title]] = unit
    cells = [c.strip() for c in rows[1].split("&")]
    if cells[:2] != ["Model", "Method"] or any(c not in METRIC_BY_LABEL for c in cells[2:]):
        raise TranscriptionError(f"{label}: unexpected header row {cells}")
    metrics = [METRIC_BY_LABEL[c] for c in cells[2:]]
    if len(metrics) != len(groups):
        raise TranscriptionError(f"{label}: {len(groups)} grouped columns, {len(metrics)} metrics")
    return groups, units, metrics


def _records(label: str, sequence: str, body: str) -> tuple[list[dict], dict[str, str]]:
    rows = [re.sub(r"\\(?:toprule|midrule|bottomrule)", "", r) for r in body.split("\\\\")]
    rows = [r for r in rows if r.strip()]
    groups, units, metrics = _header(label, rows[:2])
    out, model = [], None
    for row in rows[2:]:
        cells = [c.strip() for c in row.split("&")]
        multirow = re.fullmatch(r"\\multirow\{\d+\}\*?\{(\w+)\}", cells[0])
        if multirow:
            model = multirow[1]
        elif cells[0]:
            raise TranscriptionError(f"{label}: unexpected first cell {cells[0]!r}")
        method = cells[1]
        if model not in MODELS or method not in METHODS:
            raise TranscriptionError(f"{label}: unknown model/method {model!r}/{method!r}")
        values = cells[2:]
        if len(values) != len(metrics) or not all(NUMBER.fullmatch(v) for v in values):
            raise TranscriptionError(f"{label} {model} {method}: expected {len(metrics)} numbers, "
                                     f"got {values}")
        for group, metric, text in zip(groups, metrics, values):
            out.append({
                "table": label, "sequence": sequence, "model": MODELS[model],
                "strategy": METHODS[method], "cl_metric": group, "metric": metric,
                "value": float(text), "text": text,
                "unit": "%" if group == CL_METRICS[0] else UNITS[metric],
                "paper_model": model, "paper_method": method,
            })
    return out, units


def _annotate(records: list[dict]) -> None:
    cells = {(r["table"], r["model"], r["strategy"], r["cl_metric"], r["metric"]): r
             for r in records}
    for (table, model, strategy, group, metric), record in cells.items():
        if group == CL_METRICS[0]:
            continue
        for upper, lower in BOUNDS:
            if metric == upper:
                other = cells[(table, model, strategy, group, lower)]
                if record["value"] < other["value"]:
                    record["note"] = (f"as printed; below the same row's {LABELS[lower]} "
                                      f"({other['text']}), which no {LABELS[upper]} can be "
                                      f"({LABELS[upper]} >= {LABELS[lower]} per image)")


def transcribe(tex: str) -> dict:
    registry = get_registry()
    tex = _uncomment(tex)
    tables, records = [], []
    for block in re.findall(r"\\begin\{table\*?\}(.*?)\\end\{table\*?\}", tex, re.S):
        if not re.search(r"\\multicolumn\{\d+\}\{[^}]*\}\{Average Forgetting", block):
            continue
        label = re.search(r"\\label\{([^}]*)\}", block)[1]
        caption = _plain(_braced(block, block.index("\\caption") + len("\\caption"))[0])
        begin = block.index("\\begin{tabular}") + len("\\begin{tabular}")
        _, start = _braced(block, begin)
        body = block[start:block.index("\\end{tabular}")]
        sequence = _sequence(label, caption, registry)
        rows, units = _records(label, sequence, body)
        tables.append({"label": label, "caption": caption, "sequence": sequence,
                       "header_units": units,
                       "models": list(dict.fromkeys(r["model"] for r in rows)),
                       "strategies": list(dict.fromkeys(r["strategy"] for r in rows))})
        records += rows
    _annotate(records)
    return {"schema": 1, "source": SOURCE, "tables": tables, "results": records}


def dumps(data: dict) -> str:
    """One table and one result per line, so a change shows as one changed line."""
    head = {k: v for k, v in data.items() if k not in ("tables", "results")}
    lines = ["{"]
    lines += [f"  {json.dumps(k)}: {json.dumps(v)}," for k, v in head.items()]
    for key in ("tables", "results"):
        items = ",\n".join(f"    {json.dumps(item, ensure_ascii=False)}" for item in data[key])
        lines.append(f"  {json.dumps(key)}: [\n{items}\n  ]" + ("," if key == "tables" else ""))
    return "\n".join(lines) + "\n}\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tex", type=Path, default=TEX)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--check", action="store_true", help="compare with --out, write nothing")
    args = parser.parse_args(argv)
    if not args.tex.is_file():
        print(f"error: {args.tex}: no such file (the paper's .tex)", file=sys.stderr)
        return 2
    try:
        text = dumps(transcribe(args.tex.read_text(encoding="utf-8")))
    except TranscriptionError as exc:
        print(f"error: {args.tex}: {exc}", file=sys.stderr)
        return 2
    if args.check:
        same = args.out.is_file() and args.out.read_text(encoding="utf-8") == text
        print(f"{args.out}: " + ("up to date" if same else "differs from the .tex transcription"))
        return 0 if same else 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(text.encode("utf-8"), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
