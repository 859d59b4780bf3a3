"""Random-dot stereo pairs in the KITTI 2015 layout (image_2, image_3, disp_occ_0, disp_noc_0), for
the first stage of the default model's curriculum. Random dots carry no
monocular cue, so a network can only lower its error on them by matching.

    .venv/bin/python scripts/random_dots.py OUT [COUNT] [WIDTH] [HEIGHT] [SEED] [--soft]

Needs numpy and opencv-python-headless (the project's .venv has both). The left view is the right
one at x - d over a background and 1-3 fronto-parallel rectangles; disparities stay below 16 px.
By default the dots are sharp (one random colour per pixel) and disparities whole pixels; --soft
blurs the dots (sigma 0.8 px) and uses a slanted background with sub-pixel disparities, which the
half-resolution features of tiny did not learn to match in 800 steps.
Superseded by `stereodnn synth --random-dots` (--soft-dots); kept because tiny-synth-v3 and v4 (in git history) were trained on its output.
"""
import os
import sys

import cv2
import numpy as np


def main():
    out = sys.argv[1]
    count = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
    width = int(sys.argv[3]) if len(sys.argv) > 3 else 96
    height = int(sys.argv[4]) if len(sys.argv) > 4 else 48
    seed = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    soft = "--soft" in sys.argv
    rng = np.random.default_rng(seed)
    root = os.path.join(out, "training")
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_noc_0"):
        os.makedirs(os.path.join(root, sub), exist_ok=True)
    margin = 32
    for i in range(count):
        wide = rng.uniform(0, 255, (height, width + margin, 3)).astype(np.float32)
        if soft:
            wide = cv2.GaussianBlur(wide, (0, 0), 0.8)
        disp = np.full((height, width), rng.uniform(1, 6))
        if soft:
            disp = disp + np.linspace(0, rng.uniform(-1, 1), width)[None, :]
        for _ in range(rng.integers(1, 4)):
            x0, y0 = rng.integers(0, width - 10), rng.integers(0, height - 8)
            w, h = rng.integers(8, 40), rng.integers(6, 30)
            disp[y0:y0 + h, x0:x0 + w] = rng.uniform(4, 15)
        if not soft:
            disp = np.round(disp)
        # The right image is wide[:, margin/2 :]; left(x) = right(x - d).
        xs = (np.arange(width)[None, :] + margin // 2 - disp).astype(np.float32)
        ys = np.repeat(np.arange(height)[:, None], width, 1).astype(np.float32)
        left = cv2.remap(wide, xs, ys, cv2.INTER_LINEAR if soft else cv2.INTER_NEAREST)
        right = wide[:, margin // 2:margin // 2 + width]
        name = "%06d_10.png" % i
        cv2.imwrite(os.path.join(root, "image_2", name), np.clip(left, 0, 255).astype(np.uint8))
        cv2.imwrite(os.path.join(root, "image_3", name), np.clip(right, 0, 255).astype(np.uint8))
        d16 = (disp * 256).round().astype(np.uint16)
        cv2.imwrite(os.path.join(root, "disp_occ_0", name), d16)
        cv2.imwrite(os.path.join(root, "disp_noc_0", name), d16)


if __name__ == "__main__":
    main()
