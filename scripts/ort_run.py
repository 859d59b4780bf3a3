#!/usr/bin/env python3
"""Runs an ONNX model in ONNX Runtime (CPU) on .npy inputs and writes its first output as .npy.

Usage:
  ort_run.py --model model.onnx --input left=left.npy --input right=right.npy \
             --output disparity.npy [--threads 2] [--check]

--check validates the model with onnx.checker.check_model(full_check=True) (needs the `onnx`
package, installed by scripts/onnx_venv.sh) before running it. Exit status 1 on any error.
"""
import argparse
import sys

import numpy as np
import onnxruntime as ort


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--input", action="append", default=[], metavar="NAME=FILE.npy")
    ap.add_argument("--output", required=True, metavar="FILE.npy")
    ap.add_argument("--threads", type=int, default=2, help="intra-op threads (default 2)")
    ap.add_argument("--check", action="store_true", help="run the onnx checker first")
    args = ap.parse_args()

    if args.check:
        import onnx

        onnx.checker.check_model(onnx.load(args.model), full_check=True)

    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(args.model, sess_options=so, providers=["CPUExecutionProvider"])

    feeds = {}
    for spec in args.input:
        name, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"ort_run.py: error: --input {spec!r} is not NAME=FILE.npy")
        feeds[name] = np.ascontiguousarray(np.load(path), dtype=np.float32)
    wanted = {i.name for i in sess.get_inputs()}
    if set(feeds) != wanted:
        raise SystemExit(f"ort_run.py: error: model inputs are {sorted(wanted)}, given {sorted(feeds)}")

    (out,) = sess.run([sess.get_outputs()[0].name], feeds)
    np.save(args.output, np.ascontiguousarray(out, dtype=np.float32))
    print(f"{sess.get_outputs()[0].name} {list(out.shape)} min {out.min():.4f} max {out.max():.4f}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - one line for the caller's error message
        print(f"ort_run.py: error: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)
