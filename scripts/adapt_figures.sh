#!/usr/bin/env bash
# `stereodnn adapt` before and after, as docs/TRAINING.md reports it (about 25 min on a 2-core CPU):
#   1. the twelve OAK-D pairs of ../shared/data/oakd-unlabeled: desk, pov_controllers and toy are
#      set aside (never seen by adapt), the other nine adapted on with the defaults (10 minutes;
#      adapt itself holds back the last two of them, selfie and stairs, to validate on); the three
#      set aside are scored before and after with `adapt --check` (photometric error, left-right
#      inconsistent share), and the desk pair's disparity before and after goes to docs/images;
#   2. Aloe (fixtures/aloe): D1-all with the embedded default, after adapting on Aloe's own two
#      images (its truth unused), and after the OAK-D adaptation of step 1 (another camera).
# Prints every figure; STEREODNN_BIN names a prebuilt binary.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${STEREODNN_BIN:-target/release/stereodnn}
oakd=${OAKD:-../shared/data/oakd-unlabeled}
images=docs/images
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

[ -n "${STEREODNN_BIN:-}" ] || cargo build --release -q -p stereodnn
mkdir -p "$tmp/train" "$tmp/test"
for f in "$oakd"/*_left.png; do
    name=$(basename "$f" _left.png)
    case $name in desk | pov_controllers | toy) dest=test ;; *) dest=train ;; esac
    ln -s "$(realpath "$f")" "$tmp/$dest/${name}_left.png"
    ln -s "$(realpath "$oakd/${name}_right.png")" "$tmp/$dest/${name}_right.png"
done

echo "== OAK-D, the three pairs set aside, before"
"$bin" adapt --check --pairs "$tmp/test"
echo "== OAK-D: adapting on the other nine (defaults)"
/usr/bin/time -f "wall %e s" "$bin" adapt --pairs "$tmp/train" --out "$tmp/oakd.safetensors" --quiet
echo "== OAK-D, the three pairs set aside, after"
"$bin" adapt --check --pairs "$tmp/test" --model "$tmp/oakd.safetensors"

desk=(--left "$oakd/desk_left.png" --right "$oakd/desk_right.png")
"$bin" infer "${desk[@]}" --out "$tmp/desk-before" 2>/dev/null
"$bin" infer "${desk[@]}" --model "$tmp/oakd.safetensors" --out "$tmp/desk-after" 2>/dev/null
for which in before after; do
    "$bin" colorize --disp "$tmp/desk-$which/disparity.png" --max-disp 96 \
        --out "$images/oakd_desk_adapt_$which.png"
done

aloe=(--left fixtures/aloe/left.png --right fixtures/aloe/right.png)
score() { "$bin" score --pred "$1/disparity.png" --gt fixtures/aloe/gt_disp.png | sed -n 3p; }
echo "== Aloe D1-all: the embedded default"
"$bin" infer "${aloe[@]}" --out "$tmp/aloe-base" 2>/dev/null
score "$tmp/aloe-base"
echo "== Aloe: adapting on its own two images (defaults)"
/usr/bin/time -f "wall %e s" "$bin" adapt "${aloe[@]}" --out "$tmp/aloe.safetensors" --quiet
"$bin" infer "${aloe[@]}" --model "$tmp/aloe.safetensors" --out "$tmp/aloe-self" 2>/dev/null
score "$tmp/aloe-self"
echo "== Aloe D1-all after the OAK-D adaptation"
"$bin" infer "${aloe[@]}" --model "$tmp/oakd.safetensors" --out "$tmp/aloe-oakd" 2>/dev/null
score "$tmp/aloe-oakd"
echo "== Aloe: --test-time (20 steps on the pair, then infer)"
/usr/bin/time -f "wall %e s" "$bin" adapt --test-time "${aloe[@]}" --out "$tmp/aloe-tt" --quiet
score "$tmp/aloe-tt"
