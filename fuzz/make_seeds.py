#!/usr/bin/env python3
"""Writes the seed corpora under fuzz/corpus/<target>/ (small, hand-made files; see docs/ROBUSTNESS.md).

Usage: python3 fuzz/make_seeds.py [tiny.safetensors]   (the weights file gives the weights seeds real tensors)
"""
import json, os, struct, sys, zlib

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "corpus")


def put(target, name, data):
    d = os.path.join(ROOT, target)
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def pfm(w, h, vals, scale="-1", magic="Pf", endian="<", sep="\n"):
    return f"{magic}{sep}{w} {h}{sep}{scale}\n".encode() + b"".join(struct.pack(endian + "f", v) for v in vals)


vals = [float(1 + (i % 7) * 1.5) for i in range(12)]
put("pfm", "le_4x3.pfm", pfm(4, 3, vals))
put("pfm", "be_4x3.pfm", pfm(4, 3, vals, scale="1.0", endian=">"))
put("pfm", "inf_nan.pfm", pfm(2, 2, [float("inf"), float("nan"), -1.0, 0.0]))
put("pfm", "colour.pfm", pfm(2, 1, [0.5] * 6, magic="PF"))
put("pfm", "spaces.pfm", pfm(3, 1, [1.0, 2.0, 3.0], sep=" "))
put("pfm", "swapped.pfm", pfm(4, 3, vals, scale="1.0", endian="<"))
put("pfm", "short.pfm", pfm(4, 3, vals)[:30])
put("pfm", "huge.pfm", b"Pf\n100000 100000\n-1\n")
put("pfm", "scale_big.pfm", pfm(1, 1, [3.0], scale="-1e39"))


def npy(shape, vals, descr="<f4", version=1, fortran="False"):
    d = "{'descr': '%s', 'fortran_order': %s, 'shape': (%s), }" % (descr, fortran, ", ".join(map(str, shape)) + ("," if len(shape) == 1 else ""))
    pre = 10 if version == 1 else 12
    pad = (64 - (pre + len(d) + 1) % 64) % 64
    hd = (d + " " * pad + "\n").encode()
    ln = struct.pack("<H", len(hd)) if version == 1 else struct.pack("<I", len(hd))
    fmt = {"<f4": "<f", ">f4": ">f", "<f8": "<d"}[descr]
    return b"\x93NUMPY" + bytes([version, 0]) + ln + hd + b"".join(struct.pack(fmt, v) for v in vals)


put("npy", "v1_3x4.npy", npy((3, 4), vals))
put("npy", "v2_3x4.npy", npy((3, 4), vals, version=2))
put("npy", "be_2x2.npy", npy((2, 2), vals[:4], descr=">f4"))
put("npy", "lead1.npy", npy((1, 1, 2, 2), vals[:4]))
put("npy", "f8.npy", npy((2, 2), vals[:4], descr="<f8"))
put("npy", "fortran.npy", npy((2, 2), vals[:4], fortran="True"))
put("npy", "1d.npy", npy((4,), vals[:4]))
put("npy", "short.npy", npy((3, 4), vals)[:-5])
put("npy", "huge.npy", npy((100000, 100000), []))


def chunk(t, d):
    return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)


def png(w, h, ctype, depth, raw=None, compress=True):
    ch = {0: 1, 2: 3, 4: 2, 6: 4}[ctype]
    bpp = ch * depth // 8
    if raw is None:
        raw = b"".join(b"\0" + bytes(((x * 7 + y * 13) % 256) for x in range(w * bpp)) for y in range(h))
    out = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, ctype, 0, 0, 0))
    out += chunk(b"IDAT", zlib.compress(raw) if compress else raw)
    return out + chunk(b"IEND", b"")


put("kitti_png", "l16_4x3.png", png(4, 3, 0, 16))
put("kitti_png", "l16_zero.png", png(2, 2, 0, 16, raw=b"\0" * (2 * (1 + 4))))
put("kitti_png", "l8_4x3.png", png(4, 3, 0, 8))
put("kitti_png", "rgb8_2x2.png", png(2, 2, 2, 8))
put("kitti_png", "rgb16_2x1.png", png(2, 1, 2, 16))
put("kitti_png", "huge.png", png(100000, 100000, 0, 16, raw=b"\0" * 10))
put("kitti_png", "trunc.png", png(8, 8, 0, 16)[:50])
put("kitti_png", "not_png.png", b"hello")

put("calib", "middlebury.txt", "cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]\ncam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]\ndoffs=131.111\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=280\nisint=0\nvmin=31\nvmax=257\n")
put("calib", "middlebury_nodoffs.txt", "cam0=[700 0 30; 0 700 16; 0 0 1]\ncam1=[700 0 31; 0 700 16; 0 0 1]\nbaseline=100\n")
put("calib", "kitti_raw.txt", "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
    "P_rect_00: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0\n"
    "P_rect_01: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.728540e+02 0 0 0 1 0\n"
    "S_rect_02: 1.242000e+03 3.750000e+02\n"
    "P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n"
    "P_rect_03: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03\n")
put("calib", "kitti_odometry.txt", "P0: 7 0 6 0 0 7 1 0 0 0 1 0\nP1: 7 0 6 -3 0 7 1 0 0 0 1 0\nP2: 7 0 6 0.7 0 7 1 0 0 0 1 0\nP3: 7 0 6 -3.5 0 7 1 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
put("calib", "velo.txt", "calib_time: x\nR: 1 0 0 0 1 0 0 0 1\nT: 0.1 0.2 0.3\n")
put("calib", "velo_tr.txt", "Tr_velo_to_cam: 1 2 3 4 5 6 7 8 9 10 11 12\n")
put("calib", "kitti_focal0.txt", "P_rect_00: 1 2 3 4 5 6 7 8 9 10 11 12\nP_rect_01: 1 2 3 4 5 6 7 8 9 10 11 12\nP_rect_02: 0 0 6 0.7 0 7 1 0 0 0 1 0\nP_rect_03: 0 0 6 0.7 0 7 1 0 0 0 1 0\nR_rect_00: 1 0 0 0 1 0 0 0 1\n")


def safetensors(meta, tensors):
    """tensors: list of (name, dtype, shape, bytes)."""
    header, data = {"__metadata__": meta}, b""
    for name, dtype, shape, b in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(b)]}
        data += b
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data


meta = {"stereodnn.format_version": "1", "stereodnn.preset": "tiny", "stereodnn.max_disp": "16", "stereodnn.input": "rgb01"}
conv1 = [("features.conv1.weight", "F32", [32, 3, 5, 5], struct.pack("<f", 0.01) * 2400), ("features.conv1.bias", "F32", [32], b"\0" * 128)]
if len(sys.argv) > 1:
    b = open(sys.argv[1], "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    h = json.loads(b[8 : 8 + n])
    meta = h["__metadata__"]
    conv1 = []
    for name in ["features.conv1.weight", "features.conv1.bias", "features.convs.0.weight", "features.convs.0.bias"]:
        t = h[name]
        s, e = t["data_offsets"]
        conv1.append((name, t["dtype"], t["shape"], b[8 + n + s : 8 + n + e]))
put("weights_runtime", "tiny_first_layers.safetensors", safetensors(meta, conv1))
put("weights_runtime", "meta_only.safetensors", safetensors(meta, []))
put("weights_runtime", "ml_argmax_bigd.safetensors", safetensors(dict(meta, **{"stereodnn.preset": "ml-argmax", "stereodnn.max_disp": "100000"}), conv1[:2]))
put("weights_runtime", "odd_d.safetensors", safetensors(dict(meta, **{"stereodnn.max_disp": "15"}), conv1[:2]))
put("weights_runtime", "f16.safetensors", safetensors(meta, [("features.conv1.weight", "F16", [32, 3, 5, 5], b"\0" * 4800)]))
put("weights_runtime", "nan.safetensors", safetensors(meta, [("features.conv1.weight", "F32", [32, 3, 5, 5], struct.pack("<f", float("nan")) * 2400)]))
put("weights_runtime", "no_meta.safetensors", safetensors({}, conv1[:1]))
put("weights_runtime", "trunc.safetensors", safetensors(meta, conv1)[:200])
# The Burn reader shares the format: same seeds.
for name in os.listdir(os.path.join(ROOT, "weights_runtime")):
    put("weights_model", name, open(os.path.join(ROOT, "weights_runtime", name), "rb").read())
