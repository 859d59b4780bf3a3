#!/usr/bin/env python3
"""Times ONNX Runtime (CPU) on exported stereodnn models: median ms per run and peak memory.

Each model is timed in a fresh Python process, so its peak RSS is its own (Python + numpy +
ONNX Runtime + the session and its buffers; the RSS before the session was created is reported
as `base`). Settings: intra-op threads = --threads (default 2, like the Rust runtime bench),
one inter-op thread, sequential execution, all graph optimizations, CPU provider; inputs are
uniform random RGB in [0, 1] (seed 0) of the model's static shape. --warmup untimed runs (default
1), then at least --min-runs timed runs, more while --budget-s seconds of timing are left.

Usage:
  bench_ort.py --table5 --stereodnn target/release/stereodnn [--workdir runs/onnx]
      exports the four Table 5 rows (random weights, `stereodnn export-onnx --model NAME
      --readout full`: the paper's readout) if their .onnx files are missing, times each,
      prints a table (and JSON lines with --json).
  bench_ort.py --model a.onnx [--model b.onnx ...]      times given models, prints a table.
  bench_ort.py --model a.onnx --json                     one JSON line per model.
  bench_ort.py --model a.onnx --serve                    times on requests from stdin (used by Rust:
      `stereodnn bench --vs-onnxruntime` interleaves these runs with its own).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time

# Most timed runs of one --json timing (or of one --serve request, unless it asks for more).
MAX_RUNS = 1000

# (preset, width, height, max disparity): the rows of the paper's Table 5.
TABLE5 = [
    ("tiny", 513, 161, 48),
    ("small", 513, 161, 48),
    ("small", 1025, 321, 96),
    ("baseline", 1025, 321, 136),
]


def rss_mib() -> float:
    """Current resident set size of this process, MiB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class Session:
    """One model's ONNX Runtime session, warmed up, and the runs it has timed."""

    def __init__(self, model: str, threads: int, warmup: int = 1):
        import numpy as np
        import onnxruntime as ort

        self.model, self.threads, self.warmup, self.version = model, threads, warmup, ort.__version__
        self.base = rss_mib()
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        t0 = time.perf_counter()
        self.sess = ort.InferenceSession(model, sess_options=so, providers=["CPUExecutionProvider"])
        self.load_ms = (time.perf_counter() - t0) * 1e3
        rng = np.random.default_rng(0)
        self.feeds = {i.name: rng.random(i.shape, dtype=np.float32) for i in self.sess.get_inputs()}
        self.out_name = self.sess.get_outputs()[0].name
        for _ in range(warmup):  # allocations, kernel selection
            self.sess.run([self.out_name], self.feeds)
        self.times, self.cpu_times = [], []

    def time(self, min_runs: int, budget_s: float, max_runs: int = MAX_RUNS) -> tuple:
        """At least `min_runs` timed runs, more while `budget_s` seconds of timing are left (at
        most `max_runs` unless `min_runs` asks for more); returns this call's wall and CPU ms."""
        times, cpu_times = [], []
        start = time.perf_counter()
        while len(times) < max(min_runs, max_runs) and (
            len(times) < min_runs or time.perf_counter() - start < budget_s
        ):
            t, c = time.perf_counter(), time.process_time()
            self.sess.run([self.out_name], self.feeds)
            times.append((time.perf_counter() - t) * 1e3)
            cpu_times.append((time.process_time() - c) * 1e3)
        self.times += times
        self.cpu_times += cpu_times
        return times, cpu_times

    def summary(self) -> dict:
        def median_of(v):
            v, n = sorted(v), len(v)
            return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])

        shape = self.sess.get_inputs()[0].shape
        return {
            "model": self.model,
            "height": shape[2],
            "width": shape[3],
            "median_ms": median_of(self.times),
            "min_ms": min(self.times),
            # CPU time of all threads per run: about threads x median_ms on an idle machine; on a
            # loaded one it shows how much work a run is, whatever the wall time.
            "median_cpu_ms": median_of(self.cpu_times),
            "runs": len(self.times),
            "load_ms": self.load_ms,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # KiB on Linux
            "base_rss_mib": self.base,
            "threads": self.threads,
            "warmup": self.warmup,
            "onnxruntime": self.version,
        }


def time_one(model: str, threads: int, min_runs: int, budget_s: float, warmup: int = 1) -> dict:
    session = Session(model, threads, warmup)
    session.time(min_runs, budget_s)
    return session.summary()


def serve(model: str, threads: int, warmup: int) -> int:
    """Times `model` on request, so that a caller can interleave its own runs with these: prints
    `{"ready": true}` once the session is warm, then answers each line `time MIN_RUNS BUDGET_S
    MAX_RUNS` of stdin with `{"times_ms": [...], "cpu_ms": [...]}`, and `done` with the summary
    of every run (the JSON of --json). At the end of stdin (the caller gone) it exits quietly."""
    session = Session(model, threads, warmup)
    print(json.dumps({"ready": True, "load_ms": session.load_ms}), flush=True)
    for line in sys.stdin:
        words = line.split()
        if words[:1] == ["time"] and len(words) == 4:
            times, cpu = session.time(int(words[1]), float(words[2]), int(words[3]))
            print(json.dumps({"times_ms": times, "cpu_ms": cpu}), flush=True)
        elif words == ["done"]:
            break
        else:
            print(f"bench_ort.py: error: unknown request {line.strip()!r}", file=sys.stderr)
            return 2
    else:
        return 0
    if not session.times:
        print("bench_ort.py: error: no runs were asked for", file=sys.stderr)
        return 2
    print(json.dumps(session.summary()), flush=True)
    return 0


def child(model: str, args) -> dict:
    """Times `model` in a fresh process (isolated peak RSS)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--json", "--model", model,
           "--threads", str(args.threads), "--min-runs", str(args.min_runs), "--budget-s", str(args.budget_s),
           "--warmup", str(args.warmup)]
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def export(stereodnn: str, workdir: str, preset: str, w: int, h: int, d: int) -> str:
    path = os.path.join(workdir, f"{preset}_{w}x{h}x{d}.onnx")
    if not os.path.exists(path):
        os.makedirs(workdir, exist_ok=True)
        cmd = [stereodnn, "export-onnx", "--model", preset, "--height", str(h), "--width", str(w),
               "--max-disp", str(d), "--readout", "full", "--out", path]
        print("+", " ".join(cmd), file=sys.stderr)
        subprocess.run(cmd, check=True)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", default=[])
    ap.add_argument("--table5", action="store_true", help="export and time the four Table 5 rows")
    ap.add_argument("--stereodnn", default="target/release/stereodnn", help="CLI used to export (--table5)")
    ap.add_argument("--workdir", default="runs/onnx", help="where --table5 keeps its .onnx files")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--min-runs", type=int, default=3)
    ap.add_argument("--budget-s", type=float, default=10.0, help="seconds of timed runs per model, from the first (at least --min-runs, at most 1000 runs)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs before timing (default 1)")
    ap.add_argument("--json", action="store_true", help="print one JSON line per model")
    ap.add_argument("--serve", action="store_true", help="time one --model on requests from stdin (serve())")
    args = ap.parse_args()

    if args.serve:
        if len(args.model) != 1:
            ap.error("--serve times one --model")
        return serve(args.model[0], args.threads, args.warmup)

    if args.json and len(args.model) == 1 and not args.table5:
        print(json.dumps(time_one(args.model[0], args.threads, args.min_runs, args.budget_s, args.warmup)))
        return 0

    rows = []  # (label, model path)
    if args.table5:
        for preset, w, h, d in TABLE5:
            rows.append((f"{preset} {w}x{h}x{d}", export(args.stereodnn, args.workdir, preset, w, h, d)))
    rows += [(os.path.basename(m), m) for m in args.model]
    if not rows:
        ap.error("give --model FILE or --table5")

    load_before = os.getloadavg()[0]
    results = []
    for label, path in rows:
        r = child(path, args)
        r["label"] = label
        results.append(r)
        if args.json:
            print(json.dumps(r), flush=True)
        else:
            print(f"  {label}: {r['median_ms']:.1f} ms ({r['runs']} runs)", file=sys.stderr, flush=True)
    ver = results[0]["onnxruntime"]
    print(f"\nONNX Runtime {ver}, CPU, intra-op threads {args.threads}")
    print(f"load average (1 min): {load_before:.2f} before, {os.getloadavg()[0]:.2f} after")
    print("| model | median ms | min ms | median CPU ms | runs | peak RSS MiB | base RSS MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(f"| {r['label']} | {r['median_ms']:.1f} | {r['min_ms']:.1f} | {r['median_cpu_ms']:.0f} | {r['runs']} | "
              f"{r['peak_rss_mib']:.0f} | {r['base_rss_mib']:.0f} |")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except subprocess.CalledProcessError as e:
        print(f"bench_ort.py: error: {e}", file=sys.stderr)
        sys.exit(1)
