#!/usr/bin/env bash
# usage: smoke_matrices.sh OUTDIR  -- smoke run of every built-in strategy (scaffold-unet) and of
# each paper model (finetune) on fresh data dirs; writes one CSV report per run without run ids.
set -euo pipefail
OUT=$1; mkdir -p "$OUT"
export UNCLE_BENCH_DATA="$OUT/data"
UB=${UB:-.venv/bin/uncle-bench}
for s in finetune ewc lwf replay cmp ancl; do
  db="$OUT/$s.sqlite"; rm -f "$db"
  $UB run --model scaffold-unet --strategy $s --sequence synthetic-nyu_v2-scannet-void --preset smoke --db "$db" --workdir "$OUT/work" --quiet > "$OUT/$s.log" 2>&1
  $UB report --db "$db" --format csv | cut -d, -f2- > "$OUT/$s.csv"
done
for m in voiced fusionnet kbnet; do
  db="$OUT/$m.sqlite"; rm -f "$db"
  $UB run --model $m --strategy finetune --sequence synthetic-nyu_v2-scannet-void --preset smoke --db "$db" --workdir "$OUT/work" --quiet > "$OUT/$m.log" 2>&1
  $UB report --db "$db" --format csv | cut -d, -f2- > "$OUT/$m.csv"
done
echo ok
