"""The real validation table: a model on the six real pairs with truth, OpenCV SGBM beside it.

Models and settings are chosen on this table (the mean D1 over the six pairs and the worst pair's
ratio to SGBM), never on one pair and never on the synthetic sets alone.

    bash scripts/onnx_venv.sh && .venv/bin/pip install opencv-python-headless
    .venv/bin/python scripts/real_validation.py [--bin target/release/stereodnn] [--model M] \
        [--json out.json] [-- extra infer flags, e.g. --refine median]

The pairs: the bundled Aloe fixture (a quarter of `../shared/data/middlebury-aloe`, D = 64) and
the five scenes of `../shared/data/middlebury-small` (each folder's `max_disp`). Both methods run at
the same maximum disparity; each estimate is scored by `stereodnn score` (KITTI D1 with the
devkit's background interpolation over every pixel with truth; Middlebury bad-2 and bad-1 where
the estimate is valid; EPE of the hole-filled estimate). Prints a Markdown table.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

REPO = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
SMALL = os.path.join(REPO, "..", "shared", "data", "middlebury-small")


def pairs():
    """(name, left, right, truth, max disparity) of the six pairs."""
    aloe = os.path.join(REPO, "fixtures", "aloe")
    out = [("aloe", os.path.join(aloe, "left.png"), os.path.join(aloe, "right.png"),
            os.path.join(aloe, "gt_disp.png"), 64)]
    for name in ["cloth3", "teddy", "tsukuba", "venus", "wood2"]:
        d = os.path.join(SMALL, name)
        with open(os.path.join(d, "max_disp")) as f:
            max_disp = int(f.read().strip())
        out.append((name, os.path.join(d, "left.png"), os.path.join(d, "right.png"),
                    os.path.join(d, "disp.png"), max_disp))
    return out


def sgbm(left_path, right_path, max_disp, out_path):
    """OpenCV StereoSGBM (3-way, 5×5, uniqueness 10, speckle filter) as a KITTI 16-bit PNG."""
    sys.path.insert(0, os.path.join(REPO, "scripts"))
    from sgbm_baseline import sgbm as run_sgbm  # noqa: E402 (the one definition of the baseline)

    left = cv2.imread(left_path, cv2.IMREAD_COLOR)
    right = cv2.imread(right_path, cv2.IMREAD_COLOR)
    t = time.perf_counter()
    disp = run_sgbm(left, right, max_disp, 5)
    seconds = time.perf_counter() - t
    png = np.where(disp > 0, np.maximum(np.round(disp * 256.0), 1), 0).astype(np.uint16)
    cv2.imwrite(out_path, png)
    return seconds


def score(binary, pred, gt):
    out = subprocess.run([binary, "score", "--pred", pred, "--gt", gt, "--json"],
                         check=True, capture_output=True, text=True).stdout
    s = json.loads(out)["summary"]["all"]
    return {
        "d1_pct": s["d1_all_pct"],
        "bad2_pct": s["mb_bad_2_pct"],
        "bad1_pct": s["mb_bad_1_pct"],
        "epe_px": s["epe_filled_px"],
        "density_pct": s["density_pct"],
    }


def summary(rows):
    """What the selection rule reads of a table's rows (as in --json): the mean D1 of ours and of
    SGBM over the pairs, the worst pair against SGBM and its ratio."""
    mean_o = sum(r["ours"]["d1_pct"] for r in rows) / len(rows)
    mean_b = sum(r["sgbm"]["d1_pct"] for r in rows) / len(rows)
    worst = max(rows, key=lambda r: ratio(r["ours"]["d1_pct"], r["sgbm"]["d1_pct"]))
    return mean_o, mean_b, worst["pair"], ratio(worst["ours"]["d1_pct"], worst["sgbm"]["d1_pct"])


def ratio(ours, sgbm):
    """ours / SGBM, where SGBM without a single outlier counts as beaten by any outlier of ours
    (an infinite ratio) and tied by none."""
    if sgbm > 0:
        return ours / sgbm
    return float("inf") if ours > 0 else 1.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default=os.path.join(REPO, "target", "release", "stereodnn"))
    ap.add_argument("--model", default=None, help="bundled name or weights file (default: embedded)")
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    ap.add_argument("--only", default=None, help="comma-separated pair names")
    ap.add_argument("infer_args", nargs="*", help="extra `stereodnn infer` flags (after --)")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="stereodnn-realval-") as tmp:
        for name, left, right, gt, max_disp in pairs():
            if a.only and name not in a.only.split(","):
                continue
            out = os.path.join(tmp, name)
            cmd = [a.bin, "infer", "--left", left, "--right", right, "--max-disp", str(max_disp),
                   "--out", out] + (["--model", a.model] if a.model else []) + a.infer_args
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, text=True)
            ours_s = time.perf_counter() - t
            ours = score(a.bin, os.path.join(out, "disparity.png"), gt)
            sgbm_png = os.path.join(tmp, name + "-sgbm.png")
            sgbm_s = sgbm(left, right, max_disp, sgbm_png)
            base = score(a.bin, sgbm_png, gt)
            rows.append({"pair": name, "max_disp": max_disp, "ours": ours, "sgbm": base,
                         "ours_s": ours_s, "sgbm_s": sgbm_s})
            print(f"{name}: ours {ours['d1_pct']:.2f} %, SGBM {base['d1_pct']:.2f} %", file=sys.stderr)
    print("| real pair | D | ours D1 (bad-2, bad-1) | SGBM D1 (bad-2, bad-1) | ours / SGBM | ours EPE | SGBM EPE | ours s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        o, b = r["ours"], r["sgbm"]
        print(f"| {r['pair']} | {r['max_disp']} | {o['d1_pct']:.2f} ({o['bad2_pct']:.2f}, {o['bad1_pct']:.2f}) "
              f"| {b['d1_pct']:.2f} ({b['bad2_pct']:.2f}, {b['bad1_pct']:.2f}) | {ratio(o['d1_pct'], b['d1_pct']):.2f} "
              f"| {o['epe_px']:.3f} | {b['epe_px']:.3f} | {r['ours_s']:.2f} |")
    if rows:
        mean_o, mean_b, worst, worst_ratio = summary(rows)
        print(f"| **mean** | | **{mean_o:.2f}** | **{mean_b:.2f}** | **{ratio(mean_o, mean_b):.2f}** | | | |")
        print(f"\nworst pair against SGBM: {worst} ({worst_ratio:.2f}×); "
              f"pairs where ours ≤ SGBM: {sum(r['ours']['d1_pct'] <= r['sgbm']['d1_pct'] for r in rows)} "
              f"of {len(rows)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
