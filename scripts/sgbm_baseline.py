"""OpenCV StereoSGBM on a rectified pair, written as a KITTI 16-bit disparity PNG.

The classical baseline of the main-job issue: run it on the bundled Aloe pair and score the
result with `stereodnn score` (KITTI rule, background interpolation), exactly as our network's
output is scored.

    bash scripts/onnx_venv.sh && .venv/bin/pip install opencv-python-headless
    .venv/bin/python scripts/sgbm_baseline.py fixtures/aloe/left.png fixtures/aloe/right.png \
        --max-disp 64 --out sgbm-aloe.png
    cargo run --release -p stereodnn -- score --pred sgbm-aloe.png --gt fixtures/aloe/gt_disp.png

Development tool only: nothing in the product depends on Python or OpenCV.
"""

import argparse
import os
import sys

import cv2
import numpy as np


def sgbm(left_bgr, right_bgr, max_disp, block):
    """Semi-global matching with the parameters OpenCV's own stereo sample recommends."""
    num = max(16, (max_disp + 15) // 16 * 16)
    channels = left_bgr.shape[2]
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num,
        blockSize=block,
        P1=8 * channels * block * block,
        P2=32 * channels * block * block,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=32,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    # Fixed point with 4 fractional bits; negative = no match.
    raw = matcher.compute(left_bgr, right_bgr).astype(np.float32) / 16.0
    raw[raw <= 0] = 0.0
    return raw


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("left")
    ap.add_argument("right")
    ap.add_argument("--max-disp", type=int, default=64)
    ap.add_argument("--block", type=int, default=5)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    left = cv2.imread(a.left, cv2.IMREAD_COLOR)
    right = cv2.imread(a.right, cv2.IMREAD_COLOR)
    if left is None or right is None or left.shape != right.shape:
        sys.exit(f"cannot read a same-size pair from {a.left}, {a.right}")
    disp = sgbm(left, right, a.max_disp, a.block)
    # KITTI encoding: d · 256, at least 1 where valid, 0 = invalid.
    png = np.where(disp > 0, np.maximum(np.round(disp * 256.0), 1), 0).astype(np.uint16)
    tmp = a.out + ".tmp.png"
    if not cv2.imwrite(tmp, png):
        sys.exit(f"cannot write {a.out}")
    os.replace(tmp, a.out)
    print(f"{a.out}: {int((disp > 0).sum())} of {disp.size} pixels matched")


if __name__ == "__main__":
    main()
