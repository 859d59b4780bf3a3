#!/usr/bin/env bash
# The README's speed / accuracy table: each shipped model × refinement, time per pair at 740×500
# and 1242×375 (`stereodnn bench`, network + refinement, median of 3 runs after a warm-up) and the
# D1 / bad-2 / EPE of the bundled Aloe pair (`stereodnn demo`). The runtime engine only: the Burn
# model of `bench` would run at the file's own D (it refuses another) and adds nothing to a user's time.
#
#   cargo build --release -p stereodnn && scripts/speed_accuracy.sh [path/to/stereodnn]
#
# Run it on an otherwise idle machine: the times are wall times on all cores.
set -euo pipefail
bin=${1:-target/release/stereodnn}
echo "| model | refinement | 740×500 s | 1242×375 s | Aloe D1 % | bad-2 % | EPE px |"
echo "|---|---|---:|---:|---:|---:|---:|"
for model in small-cameras-v23 small-synth-v22 tiny-synth-v6; do
  for refine in none median mirror-median; do
    seconds() {
      "$bin" bench --model "$model" --height "$1" --width "$2" --max-disp 64 --refine "$refine" --engine runtime --repeats 3 --json 2>/dev/null |
        python3 -c 'import json,sys; r=json.loads(sys.stdin.readline()); print("%.2f" % ((r["runtime_ms"] + (r["refine_ms"] or 0)) / 1000))'
    }
    a=$(seconds 500 740)
    b=$(seconds 375 1242)
    scores=$("$bin" demo --model "$model" --refine "$refine" --json --out "$(mktemp -d)" 2>/dev/null |
      python3 -c 'import json,sys; r=json.loads(sys.stdin.readline()); print("%.2f | %.2f | %.3f" % (r["d1_all_pct"], r["bad_2_pct"], r["epe_px"]))')
    echo "| $model | $refine | $a | $b | $scores |"
  done
done
