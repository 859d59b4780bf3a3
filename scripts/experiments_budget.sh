#!/usr/bin/env bash
# The three experiments of docs/EXPERIMENTS.md at the issue-43 budget ("Plan at the issue-43
# budget" there): realistic synthetic 384×192 frames, 256×128 crops, D = 64, 2000 steps per arm,
# three seeds, scored on a separate synthetic held-out set and on the six real validation pairs.
#
#   nohup scripts/experiments_budget.sh > runs/exp43.nohup.log 2>&1 &
#
# Resumable: run the same command again after a kill, a reboot or Ctrl-C and it continues. The
# synthetic folders are rendered once (marked complete when done); each experiment keeps every
# finished arm × seed (runs/.../result.json) and continues an arm in progress from its last
# checkpoint (every 250 steps), bit-exactly. SIGTERM or SIGINT to this script stops the
# experiment after its current step with a checkpoint. Logs: $OUT/*.log; data: $DATA (both
# ignored by git).
#
# Settings (environment): BIN (default target/release/stereodnn, built when missing), OUT
# (runs/exp43), DATA (data/exp43), TRAIN_COUNT (1000 training pairs rendered), STEPS (2000), SEEDS
# (3), VAL (32 of the 64 rendered held-out pairs), NICE (19), EXPERIMENTS ("mono-vs-stereo
# supervision architecture"), STEREO_PRESET (tiny: the stereo network of mono-vs-stereo; baseline, the
# paper's, costs 2.4x the step). Changing STEPS, SEEDS or VAL for an OUT
# that already holds runs is refused by the experiments (another OUT starts afresh).
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-target/release/stereodnn}
OUT=${OUT:-runs/exp43}
DATA=${DATA:-data/exp43}
TRAIN_COUNT=${TRAIN_COUNT:-1000}
STEPS=${STEPS:-2000}
SEEDS=${SEEDS:-3}
VAL=${VAL:-32}
NICE=${NICE:-19}
EXPERIMENTS=${EXPERIMENTS:-mono-vs-stereo supervision architecture}
STEREO_PRESET=${STEREO_PRESET:-tiny}
mkdir -p "$OUT" "$DATA"

log() { echo "$(date -u +%Y-%m-%dT%H:%M:%SZ) $*" | tee -a "$OUT/budget.log" >&2; }

# The child runs in the background so that a signal to this script reaches the trap at once
# (bash waits for a foreground child before running traps) and is passed on to the child.
child=""
on_signal() {
    if [ -n "$child" ]; then
        log "stopping (pid $child finishes its step and writes a checkpoint)"
        kill -TERM "$child" 2>/dev/null || true
        wait "$child" || true
    fi
    log "stopped; rerun $0 to continue"
    exit 130
}
trap on_signal TERM INT
run() {
    "$@" &
    child=$!
    local rc=0
    wait "$child" || rc=$?
    child=""
    return "$rc"
}

if [ ! -x "$BIN" ]; then
    log "building $BIN (release)"
    run nice -n "$NICE" cargo build --release -p stereodnn >>"$OUT/build.log" 2>&1
fi

# Realistic scenes: road, indoor, street and close-up kinds, blades, shadows, highlights, texture
# scales and the camera model; truth below 63 px (the largest disparity a D = 64 network outputs).
SCENES=(--width 384 --height 192 --max-disp 63 --near-fraction 0.3 --blade-fraction 0.15
    --indoor-fraction 0.2 --street-fraction 0.3 --closeup-fraction 0.1 --shadows --specular
    --texture-scale-octaves 2 --sensor realistic)
synth() { # name count seed
    local dir="$DATA/$1"
    if [ -f "$dir/.complete" ]; then
        return
    fi
    log "rendering $dir ($2 pairs, seed $3)"
    run nice -n "$NICE" "$BIN" synth --out "$dir" --count "$2" --seed "$3" "${SCENES[@]}" --quiet \
        >>"$OUT/synth.log" 2>&1
    touch "$dir/.complete"
}
synth train "$TRAIN_COUNT" 4300
synth val 64 9430

# OpenCV's SGBM on the real pairs (Python only): once, when the virtual environment has OpenCV.
SGBM=()
if [ ! -f "$OUT/sgbm.json" ] && .venv/bin/python -c "import cv2" 2>/dev/null; then
    log "SGBM on the real pairs (scripts/real_validation.py)"
    if run .venv/bin/python scripts/real_validation.py --bin "$BIN" --json "$OUT/sgbm.json.part" \
        >>"$OUT/sgbm.log" 2>&1; then
        mv "$OUT/sgbm.json.part" "$OUT/sgbm.json"
    fi
fi
if [ -f "$OUT/sgbm.json" ]; then
    SGBM=(--sgbm-json "$OUT/sgbm.json")
else
    log "no $OUT/sgbm.json (needs .venv with opencv-python-headless): tables without the SGBM row"
fi

for exp in $EXPERIMENTS; do
    log "experiment $exp: starting or continuing ($OUT/$exp.log)"
    rc=0
    # --preset is mono-vs-stereo's stereo network; the other two keep the stored default.
    preset=baseline
    if [ "$exp" = mono-vs-stereo ]; then
        preset=$STEREO_PRESET
    fi
    run nice -n "$NICE" "$BIN" experiment "$exp" --data "$DATA/train" --val-data "$DATA/val" \
        --layout synth --val "$VAL" --crop 256x128 --max-disp 64 --steps "$STEPS" --seeds "$SEEDS" \
        --seed 42 --preset "$preset" --real-validation "${SGBM[@]}" --out "$OUT/$exp" --quiet \
        >>"$OUT/$exp.log" 2>&1 || rc=$?
    if [ "$rc" -ne 0 ]; then
        log "experiment $exp: exit $rc, see the end of $OUT/$exp.log; rerun $0 to continue"
        exit "$rc"
    fi
    log "experiment $exp: done, $OUT/$exp/table.md"
done
