#!/usr/bin/env bash
# The README's Aloe comparison: left image, OpenCV SGBM, the embedded default model, its error map,
# all at 320x277 with max disparity 64 and the same KITTI colour scale; prints both scores.
# Needs the venv of scripts/onnx_venv.sh plus `.venv/bin/pip install opencv-python-headless`.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/stereodnn
out=docs/images
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

cargo build --release -q -p stereodnn
cp fixtures/aloe/left.png "$out/aloe_left.png"

.venv/bin/python scripts/sgbm_baseline.py fixtures/aloe/left.png fixtures/aloe/right.png \
    --max-disp 64 --out "$tmp/sgbm.png"
"$bin" colorize --disp "$tmp/sgbm.png" --max-disp 64 --out "$out/aloe_sgbm.png" \
    --error-vs fixtures/aloe/gt_disp.png --error-out "$out/aloe_sgbm_error.png"
echo "== OpenCV StereoSGBM"
"$bin" score --pred "$tmp/sgbm.png" --gt fixtures/aloe/gt_disp.png

"$bin" demo --out "$tmp/demo" > "$tmp/demo.txt"
"$bin" colorize --disp "$tmp/demo/disparity.png" --max-disp 64 --out "$out/aloe_ours.png" \
    --error-vs fixtures/aloe/gt_disp.png --error-out "$out/aloe_ours_error.png"
echo "== stereodnn demo (embedded default model)"
"$bin" score --pred "$tmp/demo/disparity.png" --gt fixtures/aloe/gt_disp.png
