#!/usr/bin/env bash
# Applies the real-pair selection rule (docs/TRAINING.md, docs/RESULTS.md) to a finished training
# run: which of its candidates, if any, replaces the default model.
#
#   bash scripts/select_real.sh RUN DEFAULT_WEIGHTS [-- extra infer flags]
#
# RUN is a run directory (runs/small-cameras-3); DEFAULT_WEIGHTS the model it must beat (the
# embedded default's file, models/small-cameras-v23/weights.safetensors). The candidates, fixed
# here before anything is scored:
#   E  the run's last checkpoint;
#   B  E averaged 1:1 with the default (`stereodnn average`);
#   C  E averaged 1:2 with the default (the averaging that made small-cameras-v23).
# Each, and the default itself, is scored on the six real validation pairs with OpenCV SGBM beside
# it (scripts/real_validation.py: KITTI D1 with the devkit's background interpolation, default
# inference settings plus the extra flags). The rule: the lowest mean D1 over the six wins unless
# it makes the worst pair's ratio to SGBM worse than the default's; a candidate must beat the
# default's mean to replace it. Candidates within 0.1 points of each other are named together
# (the rule's "time decides" is for settings of one network: these cost the same). Nothing is
# embedded or copied into models/: the tables and the verdict go to stdout, the averaged files and
# each candidate's JSON to OUT (default RUN/select-real). PYTHON (default .venv-python/bin/python,
# else .venv/bin/python) needs OpenCV; STEREODNN_BIN another build.
set -euo pipefail
cd "$(dirname "$0")/.."
usage="usage: select_real.sh RUN DEFAULT_WEIGHTS [-- extra infer flags]"
run=${1:?$usage}
default=${2:?$usage}
shift 2
if [ "${1:-}" = "--" ]; then
    shift
fi
bin=${STEREODNN_BIN:-target/release/stereodnn}
out=${OUT:-$run/select-real}
python=${PYTHON:-}
if [ -z "$python" ]; then
    for p in .venv-python/bin/python .venv/bin/python; do
        if [ -x "$p" ] && "$p" -c "import cv2" 2>/dev/null; then
            python=$p
            break
        fi
    done
fi
[ -n "$python" ] || { echo "select_real.sh: no Python with OpenCV (PYTHON=..., or .venv with opencv-python-headless)" >&2; exit 2; }
[ -x "$bin" ] || { echo "select_real.sh: no $bin (cargo build --release -p stereodnn)" >&2; exit 2; }
[ -f "$default" ] || { echo "select_real.sh: no default weights file $default" >&2; exit 2; }
last=$(ls -d "$run"/checkpoints/step-* 2>/dev/null | sort | tail -1 || true)
if [ -z "$last" ] || [ ! -f "$last/weights.safetensors" ]; then
    echo "select_real.sh: $run has no checkpoint with weights" >&2
    exit 2
fi
mkdir -p "$out"
cp "$last/weights.safetensors" "$out/E.safetensors"
# `average` weighs its inputs equally: the default twice (two copies: one file per input) gives 1:2.
cp "$default" "$out/default.safetensors"
cp "$default" "$out/default-copy.safetensors"
"$bin" average --out "$out/B.safetensors" "$out/default.safetensors" "$out/E.safetensors" >/dev/null
"$bin" average --out "$out/C.safetensors" "$out/default.safetensors" "$out/default-copy.safetensors" \
    "$out/E.safetensors" >/dev/null

for c in default E B C; do
    echo "== $c ($(basename "$last") of $run)" >&2
    "$python" scripts/real_validation.py --bin "$bin" --model "$out/$c.safetensors" \
        --json "$out/$c.json.part" -- "$@" >"$out/$c.md"
    mv "$out/$c.json.part" "$out/$c.json"
done

"$python" - "$out" <<'EOF'
import json
import os
import sys

out = sys.argv[1]
sys.path.insert(0, "scripts")
from real_validation import summary  # noqa: E402 (the table's own mean and worst pair)


def scores(name):
    rows = json.load(open(os.path.join(out, name + ".json")))
    mean, sgbm_mean, worst, worst_ratio = summary(rows)
    return {"mean": mean, "sgbm_mean": sgbm_mean, "worst": worst, "worst_ratio": worst_ratio,
            "d1": {r["pair"]: r["ours"]["d1_pct"] for r in rows}}


names = ["default", "E", "B", "C"]
s = {n: scores(n) for n in names}
pairs = list(s["default"]["d1"])
print("| model | " + " | ".join(pairs) + " | mean D1 | worst / SGBM |")
print("|---|" + "---:|" * (len(pairs) + 2))
for n in names:
    cells = " | ".join(f"{s[n]['d1'][p]:.2f}" for p in pairs)
    print(f"| {n} | {cells} | {s[n]['mean']:.2f} | {s[n]['worst']} {s[n]['worst_ratio']:.2f}× |")
print(f"\nSGBM mean D1 {s['default']['sgbm_mean']:.2f} %")
base = s["default"]
ok = [n for n in ["E", "B", "C"] if s[n]["mean"] < base["mean"] and s[n]["worst_ratio"] <= base["worst_ratio"]]
if not ok:
    print("verdict: the default stays (no candidate has a lower mean D1 without a worse worst pair)")
else:
    best = min(ok, key=lambda n: s[n]["mean"])
    tied = [n for n in ok if s[n]["mean"] - s[best]["mean"] < 0.1]
    print(f"verdict: {best} replaces the default (mean {s[best]['mean']:.2f} % against "
          f"{base['mean']:.2f} %; worst {s[best]['worst']} {s[best]['worst_ratio']:.2f}× against "
          f"{base['worst_ratio']:.2f}×)" + (f"; within 0.1 points: {', '.join(tied)}" if len(tied) > 1 else ""))
EOF
