#!/usr/bin/env bash
# The learning check: both algos trained on two scenarios (figure eight: CAV agents; grid: light
# agents), then evaluated with the no-recovery reference on the same 20 seeds, seen and unseen variants.
#   FRAMES=150000 benchmarks/learning_check.sh [OUT]
set -euo pipefail
OUT=${1:-runs/learning_check}
FRAMES=${FRAMES:-150000}
for sid in figure_eight_1 grid_0; do
  for algo in ppo-attn ppo; do
    pz-train --algo "$algo" --scenario "$sid" --frames "$FRAMES" --seed 0 --out "$OUT/$sid/$algo" --quiet \
      > "$OUT.$sid.$algo.log" 2>&1 &
  done
  wait
done
for sid in figure_eight_1 grid_0; do
  unseen="${sid%_*}_unseen"
  for algo in ppo-attn ppo; do
    pz-eval "$OUT/$sid/$algo/checkpoints/final.pt" --scenario "$sid" "$unseen" --episodes 20 --seed 1000 \
      --out "$OUT/$sid/$algo/eval20.jsonl"
  done
  pz-eval --algo none --scenario "$sid" "$unseen" --episodes 20 --seed 1000 --out "$OUT/$sid/none/eval20.jsonl"
done
