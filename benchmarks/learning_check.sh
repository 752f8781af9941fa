#!/usr/bin/env bash
# The learning check: each algo trained with seed 0 on each scenario (figure eight: CAV agents; grid:
# light agents), then evaluated with the no-recovery and the expert references on the same held-out
# seeds (10000-10019), on the trained variant and its family's unseen variant, with paired differences.
#   FRAMES=150000 [SCENARIOS="figure_eight_1 grid_0"] [ALGOS="ppo-attn ppo"] [EPISODES=20] \
#     benchmarks/learning_check.sh [OUT]
# Trainings run one at a time (each is one process on one core; `time` gives its CPU time in
# OUT/<scenario>/<algo>/train.log); the evaluations use both cores.
set -euo pipefail
OUT=${1:-runs/learning_check}
FRAMES=${FRAMES:-150000}
SCENARIOS=${SCENARIOS:-figure_eight_1 grid_0}
ALGOS=${ALGOS:-ppo-attn ppo}
EPISODES=${EPISODES:-20}
SEED=10000
for sid in $SCENARIOS; do
  for algo in $ALGOS; do
    run="$OUT/$sid/$algo"
    mkdir -p "$run"
    { time pz-train --algo "$algo" --scenario "$sid" --frames "$FRAMES" --seed 0 --out "$run" --quiet; } \
      > "$run/train.log" 2>&1
  done
done
for sid in $SCENARIOS; do
  unseen="${sid%_*}_unseen"
  ref="$OUT/$sid/ref"
  mkdir -p "$ref"
  pz-eval --algo none --scenario "$sid" "$unseen" --episodes "$EPISODES" --seed "$SEED" --out "$ref/none.jsonl" \
    > "$ref/none.txt" &
  pz-eval --algo expert --scenario "$sid" "$unseen" --episodes "$EPISODES" --seed "$SEED" --out "$ref/expert.jsonl" \
    > "$ref/expert.txt" &
  wait
  for algo in $ALGOS; do
    run="$OUT/$sid/$algo"
    pz-eval "$run/checkpoints/final.pt" --scenario "$sid" "$unseen" --episodes "$EPISODES" --seed "$SEED" \
      --out "$run/eval$EPISODES.jsonl" > "$run/eval$EPISODES.txt"
    for other in none expert; do
      python -m agents.compare "$run/eval$EPISODES.jsonl" "$ref/$other.jsonl" > "$run/vs_$other.txt"
    done
  done
  python -m agents.compare "$ref/expert.jsonl" "$ref/none.jsonl" > "$ref/expert_vs_none.txt"
done
