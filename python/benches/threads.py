"""Two Python threads running two models at once against one thread running both pairs in turn:
with the GIL released during `infer`, the two threads overlap (the runtime already uses every core
through its thread pool, so the gain is what one call leaves idle: its serial parts).

    python python/benches/threads.py [--model tiny-synth-v6] [--repeats 3]
"""

import argparse
import pathlib
import threading
import time

import stereodnn

ALOE = pathlib.Path(__file__).resolve().parents[2] / "fixtures" / "aloe"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    left, right = stereodnn.read_image(ALOE / "left.png"), stereodnn.read_image(ALOE / "right.png")
    models = [stereodnn.Model(args.model), stereodnn.Model(args.model)]
    for m in models:
        m.infer(left, right, max_disp=64)  # build each model's workspace first
    best_one, best_two = float("inf"), float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for m in models:
            m.infer(left, right, max_disp=64)
        best_one = min(best_one, time.perf_counter() - t0)
        threads = [threading.Thread(target=m.infer, args=(left, right), kwargs={"max_disp": 64}) for m in models]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        best_two = min(best_two, time.perf_counter() - t0)
    print(f"model {models[0].name}: two pairs in one thread {best_one * 1e3:.0f} ms, "
          f"in two threads {best_two * 1e3:.0f} ms ({best_one / best_two:.2f}x)")


if __name__ == "__main__":
    main()
