"""Contact sheet of the twelve OAK-D indoor pairs: left image | ours | OpenCV SGBM, one row each.

The pairs (`../shared/data/oakd-unlabeled`, 640×480 grey, no truth) are where gross errors show
that no score on the labelled pairs catches (a black chair read as far background, blotchy white
walls). Both methods run at the same max disparity and are drawn with the same KITTI colour map
and scale; SGBM's holes are black. Their photometric error, which needs no truth, is what
`stereodnn eval --dataset folder --root ../shared/data/oakd-unlabeled` reports.

    bash scripts/onnx_venv.sh && .venv/bin/pip install opencv-python-headless
    .venv/bin/python scripts/oakd_contact_sheet.py --out docs/images/oakd_contact_sheet.jpg --thumb-width 240 \
        [--bin target/release/stereodnn] [--model M] [--before-model M0] [--before-bin B0] [--max-disp 64] \
        [-- extra infer flags]

With `--before-model` the sheet gets a column for that model too (left | before | ours | SGBM),
which shows what a new model changed; with `--before-bin` that column is another build's default
(what a change of the inference code changed), with both that build running that model.
"""

import argparse
import glob
import os
import subprocess
import sys
import tempfile

import cv2
import numpy as np

REPO = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
OAKD = os.path.join(REPO, "..", "shared", "data", "oakd-unlabeled")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default=os.path.join(REPO, "target", "release", "stereodnn"))
    ap.add_argument("--model", default=None)
    ap.add_argument("--before-model", default=None, help="an earlier model, drawn in a column before ours")
    ap.add_argument("--before-bin", default=None, help="another build, drawn in a column before ours")
    ap.add_argument("--max-disp", type=int, default=64, help="px; the pairs' disparities are 7–34 px")
    ap.add_argument("--out", required=True)
    ap.add_argument("--thumb-width", type=int, default=320)
    ap.add_argument("infer_args", nargs="*")
    a = ap.parse_args()
    before = a.before_model is not None or a.before_bin is not None
    sys.path.insert(0, os.path.join(REPO, "scripts"))
    from sgbm_baseline import sgbm  # noqa: E402 (the one definition of the baseline)

    lefts = sorted(glob.glob(os.path.join(OAKD, "*_left.png")))
    rows = []
    with tempfile.TemporaryDirectory(prefix="stereodnn-oakd-") as tmp:
        for left in lefts:
            name = os.path.basename(left)[: -len("_left.png")]
            right = left.replace("_left.png", "_right.png")
            estimates = []
            models = ([("before", a.before_model, a.before_bin or a.bin)] if before else []) + [("ours", a.model, a.bin)]
            for tag, model, binary in models:
                out = os.path.join(tmp, f"{name}-{tag}")
                cmd = [binary, "infer", "--left", left, "--right", right, "--max-disp", str(a.max_disp),
                       "--out", out] + (["--model", model] if model else []) + a.infer_args
                subprocess.run(cmd, check=True, capture_output=True, text=True)
                estimates.append(os.path.join(out, "disparity.png"))
            sgbm_png = os.path.join(tmp, name + "-sgbm.png")
            l8 = cv2.imread(left, cv2.IMREAD_COLOR)
            r8 = cv2.imread(right, cv2.IMREAD_COLOR)
            d = sgbm(l8, r8, a.max_disp, 5)
            cv2.imwrite(sgbm_png, np.where(d > 0, np.maximum(np.round(d * 256.0), 1), 0).astype(np.uint16))
            colours = []
            for k, src in enumerate(estimates + [sgbm_png]):
                dst = os.path.join(tmp, f"{name}-{k}-c.png")
                subprocess.run([a.bin, "colorize", "--disp", src, "--out", dst, "--max-disp", str(a.max_disp)],
                               check=True, capture_output=True, text=True)
                colours.append(cv2.imread(dst, cv2.IMREAD_COLOR))
            h = int(round(l8.shape[0] * a.thumb_width / l8.shape[1]))
            thumbs = [cv2.resize(x, (a.thumb_width, h), interpolation=cv2.INTER_AREA) for x in [l8] + colours]
            row = np.concatenate(thumbs, axis=1)
            cv2.putText(row, name, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 255, 255), 1, cv2.LINE_AA)
            rows.append(row)
            print(f"{name}: done", file=sys.stderr)
    header = np.full((26, rows[0].shape[1], 3), 255, np.uint8)
    labels = ["left"] + (["before"] if before else []) + ["ours", "OpenCV SGBM"]
    for k, label in enumerate(labels):
        cv2.putText(header, label, (k * a.thumb_width + 6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                    cv2.LINE_AA)
    sheet = np.concatenate([header] + rows, axis=0)
    stem, ext = os.path.splitext(a.out)
    tmp_out = stem + ".tmp" + (ext or ".png")
    cv2.imwrite(tmp_out, sheet, [cv2.IMWRITE_JPEG_QUALITY, 88])
    os.replace(tmp_out, a.out)
    print(f"{a.out}: {len(rows)} pairs", file=sys.stderr)


if __name__ == "__main__":
    main()
