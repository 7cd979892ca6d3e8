#!/usr/bin/env bash
# The policy issue's end-to-end target on this machine: scripted demonstrations → compensated training
# pairs → CPU-trained default policy → gates → 16 seeded closed-loop episodes with the oracle phase,
# and the TCN phase predictor. Usage: benchmarks/e2e_policy.sh OUT_DIR [EPISODES]
# (40 episodes ≈ 40 min, training ≈ 20–30 min, the closed loop ≈ 15 min on the 2-core machine).
set -euo pipefail
OUT=${1:?usage: e2e_policy.sh OUT_DIR [EPISODES]}
EPISODES=${2:-40}
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
lapdrake demos --episodes "$EPISODES" --out "$OUT/demos" --layout invivo --seed 100 --duration 13
lapdrake replay "$OUT/demos" --export "$OUT/pairs"
lapdrake train --data "$OUT/pairs" --config diagrams/policy_default.yaml --out "$OUT/ckpt.pt" --no-progress
lapdrake gates --ckpt "$OUT/ckpt.pt" --data "$OUT/pairs" --json "$OUT/gates.json" || true  # a REJECTED policy is still evaluated
python benchmarks/bench_protocol.py --policy "$OUT/ckpt.pt" --phase oracle --out "$OUT/closed_loop.json"
lapdrake train-phase --data "$OUT/pairs" --out "$OUT/phase.pt" --encoder-ckpt "$OUT/ckpt.pt" --no-progress
