#!/usr/bin/env bash
# The pictures of the generator's scene kinds (README, docs/REFERENCE.md): one 640×320 pair of each
# kind with D = 128, shadows, highlights, texture scales and the realistic sensor, written as
# docs/images/synth_kind_<kind>.png (left view) and synth_kind_<kind>_disp.png (its truth, KITTI
# colours to 128 px).
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${STEREODNN_BIN:-target/release/stereodnn}
[ -n "${STEREODNN_BIN:-}" ] || cargo build --release -q -p stereodnn
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
look=(--width 640 --height 320 --max-disp 127 --shadows --specular --texture-scale-octaves 2 --sensor realistic)
seed=20
for kind in default indoor street closeup; do
    case $kind in
    default) frac=(--near-fraction 0.5 --blade-fraction 0.15) ;;
    *) frac=(--"$kind"-fraction 1) ;;
    esac
    seed=$((seed + 1))
    "$bin" synth --out "$tmp/$kind" --count 1 --seed "$seed" "${look[@]}" "${frac[@]}" >/dev/null
    cp "$tmp/$kind/training/image_2/000000_10.png" "docs/images/synth_kind_$kind.png"
    "$bin" colorize --disp "$tmp/$kind/training/disp_occ_0/000000_10.png" --max-disp 128 \
        --out "docs/images/synth_kind_${kind}_disp.png" >/dev/null
done
echo "wrote docs/images/synth_kind_{default,indoor,street,closeup}{,_disp}.png"
