#!/usr/bin/env bash
# Criterion medians of one env benchmark filter at a base commit and at the working tree, run
# alternately (base, new, base, new, ...) so that the shared machine's drift hits both alike.
#
#   experiments/scripts/bench_side_by_side.sh BASE_COMMIT 'BENCH_FILTER' [ROUNDS]
#   e.g. experiments/scripts/bench_side_by_side.sh d3b4d2e 'batch_paper-exp-sine-pcc/(scalar|lanes)$' 3
#
# The base is built in a worktree under /tmp with its own target directory (a release build, a
# few minutes the first time). Prints one line per run and benchmark: which, round, median.
set -euo pipefail
base=${1:?base commit}
filter=${2:?criterion filter}
rounds=${3:-3}
root=$(git rev-parse --show-toplevel)
tree=/tmp/funnelbot-bench-base-$base
if [ ! -d "$tree" ]; then git -C "$root" worktree add -f "$tree" "$base" -q; fi
bench_bin() { # the rollout bench executable of a checkout ($1) with target directory $2
  (cd "$1" && CARGO_TARGET_DIR="$2" cargo bench -p funnelbot-env --bench rollout --no-run --message-format=json 2>/dev/null) |
    python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "rollout":
        print(m["executable"])' | tail -1
}
base_bin=$(bench_bin "$tree" "$tree/target")
new_bin=$(bench_bin "$root" "$root/target")
for r in $(seq "$rounds"); do
  for which in base new; do
    bin=$([ "$which" = new ] && echo "$new_bin" || echo "$base_bin")
    "$bin" --bench "$filter" --warm-up-time 1 --measurement-time 3 --noplot 2>&1 |
      awk -v w="$which" -v r="$r" '/^[A-Za-z_]/ && !/time:/ {name=$1} /^ +time:/ && $5 ~ /s$/ {print w, r, name, $4, $5}'
  done
done
