#!/usr/bin/env bash
# How a model's accuracy depends on the scale the pair is resized by before the network (the
# disparity is brought back to the pair's size): on the bundled Aloe pair (`demo --scale`, D1/EPE
# against its truth), on the first N held-out synthetic pairs (`eval --scale`, D1/EPE, ratio of
# sums), and on the 12 OAK-D pairs without truth (`eval --dataset folder`, photometric error).
# Max disparity follows the scale (64·s network pixels, rounded to even as the networks need).
#
#   bash scripts/scale_sweep.sh [MODEL] [SCALES] [N]      # defaults: embedded, "1 1.25 1.5 2", 40
#
# Needs data/synth-test-mix (see configs/curriculum/small-5-restart.toml for its synth command).
# Takes ~15 min on the 2-core box for small.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${STEREODNN_BIN:-target/release/stereodnn}
model=${1:+--model $1}
scales=${2:-1 1.25 1.5 2}
n=${3:-40}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# Prints the named fields of a JSON document on stdin, tab-separated.
fields() {
    python3 -c 'import json, sys
doc = json.load(sys.stdin)
out = []
for path in sys.argv[1:]:
    v = doc
    for k in path.split("."):
        v = v[int(k)] if k.isdigit() else v[k]
    out.append(f"{v:.4f}" if isinstance(v, float) else str(v))
print("\t".join(out))' "$@"
}
printf 'scale\taloe_d1_pct\taloe_epe_px\tsynth_d1_pct\tsynth_epe_px\toakd_photometric\n'
for s in $scales; do
    d=$(awk -v s="$s" 'BEGIN { printf "%d", 2 * int(32 * s + 0.5) }')
    # shellcheck disable=SC2086
    aloe=$("$bin" demo $model --scale "$s" --json --out "$tmp/aloe" | fields d1_all_pct epe_px)
    # shellcheck disable=SC2086
    syn=$("$bin" eval $model --dataset synthetic --root data/synth-test-mix --limit "$n" --scale "$s" \
        --max-disp "$d" --json --quiet | fields models.0.summary.all.d1_all_pct models.0.summary.all.epe_px)
    # shellcheck disable=SC2086
    oak=$("$bin" eval $model --dataset folder --root ../shared/data/oakd-unlabeled --scale "$s" \
        --max-disp "$d" --json --quiet | fields models.0.photometric)
    printf '%s\t%s\t%s\t%s\n' "$s" "$aloe" "$syn" "$oak"
done
