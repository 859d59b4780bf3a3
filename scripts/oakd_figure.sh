#!/usr/bin/env bash
# The README's own-camera picture: the bundled OAK-D "desk" pair through `infer --stereo-calib`
# with the embedded default model: the rectified left image, its disparity (KITTI colours, 0 to
# 64 px) and the bird's-eye view of the point cloud (within 5 m), all in docs/images.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${STEREODNN_BIN:-target/release/stereodnn}
out=docs/images
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

[ -n "${STEREODNN_BIN:-}" ] || cargo build --release -q -p stereodnn
"$bin" infer --left fixtures/oakd/desk_left.png --right fixtures/oakd/desk_right.png \
    --stereo-calib fixtures/oakd/stereo.yaml --out "$tmp/out"
cp "$tmp/out/left_rectified.png" "$out/oakd_desk_left.png"
"$bin" colorize --disp "$tmp/out/disparity.png" --max-disp 64 --out "$out/oakd_desk_disparity.png"
"$bin" colorize --disp "$tmp/out/disparity.png" --calib "$tmp/out/rectification.json" \
    --image "$tmp/out/left_rectified.png" --max-depth-m 5 --topdown-width 480 \
    --topdown "$out/oakd_desk_topdown.png" --out "$tmp/colour.png"
