#!/usr/bin/env bash
# Hunt for bad-input bugs: run every property test ROUNDS times with fresh random examples (the default
# suite is derandomized, so CI always draws the same ones). Each failure prints a reproduce blob; turn it
# into a fixed test before the fix.   Usage: benchmarks/fuzz_explore.sh [ROUNDS] [test files...]
set -u
rounds=${1:-5}
case "$rounds" in ''|*[!0-9]*) echo "fuzz_explore.sh: ROUNDS must be a whole number, not '$rounds'" >&2; exit 2;; esac
shift || true
files=("$@")
[ ${#files[@]} -eq 0 ] && files=(tests/)
cd "$(dirname "$0")/.."
failed=0
for i in $(seq 1 "$rounds"); do
  echo "== round $i of $rounds"
  # -m hypothesis: the property tests only (Hypothesis marks each of them).
  python -m pytest -q -p no:cacheprovider --hypothesis-profile=explore -m "hypothesis and not slow" \
      "${files[@]}" || failed=$((failed + 1))
done
echo "rounds failed: $failed of $rounds"
[ "$failed" -eq 0 ]
