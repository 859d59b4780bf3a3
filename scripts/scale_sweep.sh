#!/usr/bin/env bash
# How a model's accuracy depends on `infer --scale` (the pair resized before the network, the
# disparity resized back): on the bundled Aloe pair (D1/EPE against its truth), on the first N
# held-out synthetic pairs (D1/EPE, ratio of sums), and on the 12 OAK-D pairs without truth
# (photometric error, scripts/photometric_error.py). Max disparity follows the scale (64·s).
#
#   bash scripts/scale_sweep.sh [MODEL] [SCALES] [N]      # defaults: embedded, "1 1.25 1.5 2", 40
#
# Needs data/synth-test-mix (see configs/curriculum/small-5-restart.toml for its synth command)
# and .venv with numpy and opencv-python-headless. Takes ~15 min on the 2-core box for small.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${STEREODNN_BIN:-target/release/stereodnn}
model=${1:+--model $1}
scales=${2:-1 1.25 1.5 2}
n=${3:-40}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
synth=data/synth-test-mix/training
oakd=../shared/data/oakd-unlabeled
mkdir -p "$tmp/sl" "$tmp/sr" "$tmp/ol" "$tmp/or"
for f in $(ls "$synth/image_2" | head -n "$n"); do
    ln -s "$PWD/$synth/image_2/$f" "$tmp/sl/$f"
    ln -s "$PWD/$synth/image_3/$f" "$tmp/sr/$f"
done
for f in "$oakd"/*_left.png; do
    name=$(basename "$f" _left.png)
    ln -s "$(realpath "$f")" "$tmp/ol/$name.png"
    ln -s "$(realpath "$oakd/${name}_right.png")" "$tmp/or/$name.png"
done
printf 'scale\taloe_d1_pct\taloe_epe_px\tsynth_d1_pct\tsynth_epe_px\n'
photo=()
for s in $scales; do
    d=$(awk -v s="$s" 'BEGIN { printf "%d", 64 * s }')
    # shellcheck disable=SC2086
    "$bin" infer $model --left fixtures/aloe/left.png --right fixtures/aloe/right.png \
        --scale "$s" --max-disp "$d" --out "$tmp/aloe-$s" 2>/dev/null
    aloe=$("$bin" score --pred "$tmp/aloe-$s/disparity.png" --gt fixtures/aloe/gt_disp.png |
        awk '$1 == "all" && !done { print $4 "\t" $6; done = 1 }')
    # shellcheck disable=SC2086
    "$bin" infer $model --left "$tmp/sl" --right "$tmp/sr" --scale "$s" --max-disp "$d" \
        --out "$tmp/synth-$s" 2>/dev/null
    for p in "$tmp/synth-$s"/*/; do
        "$bin" score --json --pred "$p/disparity.png" --gt "$synth/disp_occ_0/$(basename "$p").png"
    done > "$tmp/synth-$s.json"
    syn=$(python3 - "$tmp/synth-$s.json" <<'PY'
import json, sys
text, dec, i, out, pix, err = open(sys.argv[1]).read(), json.JSONDecoder(), 0, 0, 0, 0.0
while text[i:].strip():
    i += len(text[i:]) - len(text[i:].lstrip())
    r, i = dec.raw_decode(text, i)
    k = r["counts"]["all"]["kitti"]
    out, pix, err = out + k["outliers_all"], pix + k["pixels_all"], err + r["summary"]["all"]["epe_px"] * k["pixels_all"]
print(f"{100 * out / pix:.2f}\t{err / pix:.3f}")
PY
)
    printf '%s\t%s\t%s\n' "$s" "$aloe" "$syn"
    # shellcheck disable=SC2086
    "$bin" infer $model --left "$tmp/ol" --right "$tmp/or" --scale "$s" --max-disp "$d" \
        --out "$tmp/oakd-$s" 2>/dev/null
    photo+=("$tmp/oakd-$s")
done
echo "OAK-D photometric error (lower is better), columns in the order of the scales: $scales"
.venv/bin/python scripts/photometric_error.py "$tmp/ol" "$tmp/or" "${photo[@]}" | sed "s#$tmp/##g"
