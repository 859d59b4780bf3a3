#!/usr/bin/env python3
"""OpenCV's stereo rectification of calibrations given on stdin, for the agreement test of
crates/stereodnn-calib (tests/opencv.rs).

stdin: {"map_dir": DIR or null, "cases": [{"K1": 3x3, "D1": [..], "K2": 3x3, "D2": [..],
        "R": 3x3, "T": [3], "size": [w, h]}, ...]}
stdout: {"opencv": version, "cases": [{"R1", "R2", "P1", "P2", "Q"}, ...]} from
        cv2.stereoRectify(..., flags=cv2.CALIB_ZERO_DISPARITY, alpha=0); with map_dir, each case's
        cv2.initUndistortRectifyMap(K, D, R_k, P_k, size, CV_32FC1) maps are written there as raw
        little-endian float32, row-major: case{i}_{left|right}_{x|y}.f32.
"""
import json
import os
import sys

import cv2
import numpy as np


def dist(values):
    return np.array(values, dtype=np.float64).reshape(1, -1) if values else None


def main():
    req = json.load(sys.stdin)
    map_dir = req.get("map_dir")
    out = []
    for i, c in enumerate(req["cases"]):
        k1, k2 = np.array(c["K1"], np.float64), np.array(c["K2"], np.float64)
        d1, d2 = dist(c["D1"]), dist(c["D2"])
        r = np.array(c["R"], np.float64)
        t = np.array(c["T"], np.float64).reshape(3, 1)
        size = (int(c["size"][0]), int(c["size"][1]))
        r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
            k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
        )
        if map_dir:
            for name, (k, d, rk, pk) in {"left": (k1, d1, r1, p1), "right": (k2, d2, r2, p2)}.items():
                mx, my = cv2.initUndistortRectifyMap(k, d, rk, pk, size, cv2.CV_32FC1)
                mx.astype("<f4").tofile(os.path.join(map_dir, f"case{i}_{name}_x.f32"))
                my.astype("<f4").tofile(os.path.join(map_dir, f"case{i}_{name}_y.f32"))
        out.append({"R1": r1.tolist(), "R2": r2.tolist(), "P1": p1.tolist(), "P2": p2.tolist(), "Q": q.tolist()})
    json.dump({"opencv": cv2.__version__, "cases": out}, sys.stdout)


if __name__ == "__main__":
    main()
