"""Photometric error of predicted left disparities on rectified pairs without ground truth.

    python scripts/photometric_error.py LEFT_DIR RIGHT_DIR PRED_DIR [PRED_DIR ...]

LEFT_DIR/NAME.png and RIGHT_DIR/NAME.png are a pair; PRED_DIR/NAME/disparity.pfm is what
`stereodnn infer --left LEFT_DIR --right RIGHT_DIR --out PRED_DIR` wrote for it. The right image is
warped into the left view through the prediction (bilinear, left(x) ~ right(x - d)) and compared
with the paper's image term, 0.85 (1 - SSIM) / 2 + 0.15 |L1|, 3x3 SSIM on grey, over the pixels whose
source lies inside the right image. One row per pair, one column per PRED_DIR, then the mean.
A weak proxy for accuracy (textureless areas match at many disparities), used to compare inference
settings on real pairs that have no truth, such as ../shared/data/oakd-unlabeled.
"""
import os
import sys

import cv2
import numpy as np


def read_pfm(path):
    with open(path, "rb") as f:
        if f.readline().strip() != b"Pf":
            sys.exit(f"{path}: not a one-channel PFM")
        width, height = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    # PFM stores the bottom row first.
    return data.reshape(height, width)[::-1].astype(np.float64)


def ssim(a, b):
    k, c1, c2 = (3, 3), 0.01**2, 0.03**2
    mu_a, mu_b = cv2.blur(a, k), cv2.blur(b, k)
    var_a = cv2.blur(a * a, k) - mu_a**2
    var_b = cv2.blur(b * b, k) - mu_b**2
    cov = cv2.blur(a * b, k) - mu_a * mu_b
    return ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))


def grey(path):
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        sys.exit(f"{path}: cannot read the image")
    return img.astype(np.float64) / 255.0


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    left_dir, right_dir, preds = sys.argv[1], sys.argv[2], sys.argv[3:]
    names = sorted(os.path.splitext(n)[0] for n in os.listdir(left_dir) if n.endswith(".png"))
    errors = {p: [] for p in preds}
    print("pair", *preds, sep="\t")
    for name in names:
        left = grey(f"{left_dir}/{name}.png")
        right = grey(f"{right_dir}/{name}.png")
        height, width = left.shape
        rows = np.repeat(np.arange(height, dtype=np.float32)[:, None], width, axis=1)
        line = [name]
        for p in preds:
            disp_px = read_pfm(f"{p}/{name}/disparity.pfm")
            src_x = (np.arange(width)[None, :] - disp_px).astype(np.float32)
            warped = cv2.remap(right, src_x, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            err = 0.85 * np.clip((1 - ssim(left, warped)) / 2, 0, 1) + 0.15 * np.abs(left - warped)
            errors[p].append(err[src_x >= 0].mean())
            line.append(f"{errors[p][-1]:.4f}")
        print(*line, sep="\t")
    print("mean", *[f"{np.mean(errors[p]):.4f}" for p in preds], sep="\t")


if __name__ == "__main__":
    main()
