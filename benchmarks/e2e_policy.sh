#!/usr/bin/env bash
# The policy issue's end-to-end run, one command: scripted demonstrations → quality check → compensated
# training pairs → the default policy → gates → 16 seeded closed-loop episodes with the oracle phase →
# the TCN phase predictor and the same 16 episodes with it → the same 16 with the latency-faithful
# simulation (the FR3's command response and the measured inference time). Resumable: rerun the same command after a stop and finished stages are kept
# (the corpus is appended to, training continues from its last checkpoint, episodes already evaluated
# are not run again).
#
#   benchmarks/e2e_policy.sh OUT_DIR [EPISODES] [WORKERS] [STEPS]
#
# EPISODES (default 40) demonstrations from seed 100, of 15 s: the evaluation's length (with 13 s the
# policy was never shown the 2 s after the cut, and its largest RCM errors came there). WORKERS
# (default 2) parallel Ray tasks for the corpus and the evaluation. STEPS (default: the config's 6000)
# training steps; 200 demonstrations were still improving at 6000 (val MAE 0.054) and reached 0.036 at
# 14000. Given a larger STEPS than a finished checkpoint has, training resumes to it (the LR schedule
# restarts over the longer span). On the 2-core machine a demonstration takes ~45 s of one core, 6000
# training steps ~20–30 min on one thread, the closed loop ~8 min with 2 workers; 200 episodes ≈ 75 min
# of corpus with 2 workers.
set -euo pipefail
OUT=${1:?usage: e2e_policy.sh OUT_DIR [EPISODES] [WORKERS] [STEPS]}
EPISODES=${2:-40}
WORKERS=${3:-2}
STEPS=${4:+--steps $4}
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
APPEND=""
[ -d "$OUT/demos" ] && APPEND="--append"
lapdrake demos --episodes "$EPISODES" --out "$OUT/demos" --layout invivo --seed 100 --duration 15 \
  --workers "$WORKERS" $APPEND
lapdrake corpus check "$OUT/demos" | tee "$OUT/corpus_check.txt" || true  # the export applies the filter
lapdrake replay "$OUT/demos" --export "$OUT/pairs"
RESUME=""
[ -f "$OUT/ckpt.pt" ] && RESUME="--resume"
lapdrake train --data "$OUT/pairs" --config diagrams/policy_default.yaml --out "$OUT/ckpt.pt" --no-progress $RESUME $STEPS
lapdrake gates --ckpt "$OUT/ckpt.pt" --data "$OUT/pairs" --json "$OUT/gates.json" || true  # a REJECTED policy is still evaluated
lapdrake evaluate --policy "$OUT/ckpt.pt" --phase oracle --episodes 16 --duration 15 --workers "$WORKERS" \
  --out "$OUT/closed_loop"
lapdrake train-phase --data "$OUT/pairs" --out "$OUT/phase.pt" --encoder-ckpt "$OUT/ckpt.pt" --no-progress
lapdrake evaluate --policy "$OUT/ckpt.pt" --phase tcn --phase-ckpt "$OUT/phase.pt" --episodes 16 --duration 15 \
  --workers "$WORKERS" --out "$OUT/closed_loop_tcn"
lapdrake evaluate --policy "$OUT/ckpt.pt" --phase oracle --latency-faithful --episodes 16 --duration 15 \
  --workers "$WORKERS" --out "$OUT/closed_loop_latency_faithful"
