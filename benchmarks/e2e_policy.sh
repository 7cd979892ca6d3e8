#!/usr/bin/env bash
# The policy issue's end-to-end run, one command that reproduces a selection: scripted demonstrations →
# quality check → compensated training pairs → the default policy → gates → the selection in the
# deployed loop (`lapdrake evaluate --selection`: the four cells instant, latency_faithful, blind_image
# and open_loop_replay on the same 16 seeds, OUT/selection_deployed.json with each blind row's Fisher p
# on full approach) → the fp16 checkpoint and its card in OUT/policy_selected (benchmarks/ship_policy.py)
# → the TCN phase predictor and the same 16 episodes with it. Resumable: rerun the
# same command after a stop and finished stages are kept (the corpus is appended to, training continues
# from its last checkpoint, episodes already evaluated are not run again).
#
#   benchmarks/e2e_policy.sh OUT_DIR [EPISODES] [WORKERS] [STEPS] [SCENARIO] [CONFIG]
#
# EPISODES (default 40) demonstrations from seed 100, of 15 s: the evaluation's length (with 13 s the
# policy was never shown the 2 s after the cut, and its largest RCM errors came there). WORKERS
# (default 2) parallel Ray tasks for the corpus and the evaluation. STEPS (default: the config's 6000)
# training steps; 200 demonstrations were still improving at 6000 (val MAE 0.054) and reached 0.036 at
# 14000. Given a larger STEPS than a finished checkpoint has, training resumes to it (the LR schedule
# restarts over the longer span). SCENARIO (default diagrams/sim.yaml): the scene the demonstrations are
# drawn over and every cell is evaluated on; diagrams/sim_wide.yaml is the widened one
# (docs/scene_randomisation.md): the demonstrations and the selection must share it. CONFIG (default
# diagrams/policy_default.yaml): the policy config; diagrams/policy_relabelled.yaml trains on
# demonstrations relabelled through the FR3's response (docs/latency-execution.md). On the 2-core
# machine a demonstration takes ~45 s of one core, 6000 training steps ~20–30 min on one thread, one
# cell's 16 episodes ~8 min with 2 workers (the selection's four ~35 min); 200 episodes ≈ 75 min of
# corpus with 2 workers.
set -euo pipefail
OUT=${1:?usage: e2e_policy.sh OUT_DIR [EPISODES] [WORKERS] [STEPS] [SCENARIO] [CONFIG]}
EPISODES=${2:-40}
WORKERS=${3:-2}
STEPS=${4:+--steps $4}
SCENARIO=${5:-diagrams/sim.yaml}
CONFIG=${6:-diagrams/policy_default.yaml}
cd "$(dirname "$0")/.."
for f in "$SCENARIO" "$CONFIG"; do
  [ -f "$f" ] || { echo "e2e_policy.sh: $f: no such file" >&2; exit 2; }
done
mkdir -p "$OUT"
APPEND=""
[ -d "$OUT/demos" ] && APPEND="--append"
lapdrake demos --episodes "$EPISODES" --out "$OUT/demos" --layout invivo --seed 100 --duration 15 \
  --scenario "$SCENARIO" --workers "$WORKERS" $APPEND
lapdrake corpus check "$OUT/demos" | tee "$OUT/corpus_check.txt" || true  # the export applies the filter
lapdrake replay "$OUT/demos" --export "$OUT/pairs"
RESUME=""
[ -f "$OUT/ckpt.pt" ] && RESUME="--resume"
lapdrake train --data "$OUT/pairs" --config "$CONFIG" --out "$OUT/ckpt.pt" --no-progress $RESUME $STEPS
lapdrake gates --ckpt "$OUT/ckpt.pt" --data "$OUT/pairs" --json "$OUT/gates.json" || true  # a REJECTED policy is still evaluated
lapdrake evaluate --selection --policy "$OUT/ckpt.pt" --replay-pairs "$OUT/pairs" --scenario "$SCENARIO" \
  --episodes 16 --duration 15 --workers "$WORKERS" --out "$OUT/selection" \
  --note "benchmarks/e2e_policy.sh $* ($EPISODES demonstrations on $SCENARIO)"
cp "$OUT/selection/selection_deployed.json" "$OUT/selection_deployed.json"
# The shippable folder and its card (docs/selection.md, "Shipping the selected policy"); rerun with
# --out models/policy_selected to make it the package's `--policy selected`.
python benchmarks/ship_policy.py "$OUT/ckpt.pt" --selection "$OUT/selection_deployed.json" \
  --gates "$OUT/gates.json" --out "$OUT/policy_selected"
lapdrake train-phase --data "$OUT/pairs" --out "$OUT/phase.pt" --encoder-ckpt "$OUT/ckpt.pt" --no-progress
lapdrake evaluate --policy "$OUT/ckpt.pt" --phase tcn --phase-ckpt "$OUT/phase.pt" --episodes 16 --duration 15 \
  --scenario "$SCENARIO" --workers "$WORKERS" --out "$OUT/closed_loop_tcn"
