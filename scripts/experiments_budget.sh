#!/usr/bin/env bash
# The three experiments of docs/EXPERIMENTS.md at the issue-43 budget ("Plan at the issue-43
# budget" there): realistic synthetic 384×192 frames, 256×128 crops, D = 64, 2000 steps per arm,
# three seeds, scored on a separate synthetic held-out set and on the six real validation pairs.
# Every arm of a network starts from that network's common start (a short D = 16 curriculum, made
# first, below), since none leaves a random start at D = 64 within 2000 steps.
#
#   nohup scripts/experiments_budget.sh > runs/exp43-started.nohup.log 2>&1 &
#
# Resumable: run the same command again after a kill, a reboot or Ctrl-C and it continues. The
# synthetic folders are rendered once (marked complete when done); each experiment keeps every
# finished arm × seed (runs/.../result.json) and continues an arm in progress from its last
# checkpoint (every 250 steps), bit-exactly. SIGTERM or SIGINT to this script stops the
# experiment after its current step with a checkpoint. Logs: $OUT/*.log; data: $DATA (both
# ignored by git).
#
# Settings (environment): BIN (default target/release/stereodnn, built when missing), OUT
# (runs/exp43-started; runs/exp43 holds the first arms, from random starts), DATA (data/exp43), TRAIN_COUNT (1000 training pairs rendered), STEPS (2000), LR (1e-4: from a start 1e-3
# measured worse, docs/EXPERIMENTS.md), SEEDS
# (3), VAL (32 of the 64 rendered held-out pairs), NICE (19), EXPERIMENTS ("mono-vs-stereo
# supervision architecture"), STEREO_PRESET (tiny: the stereo network of mono-vs-stereo; baseline, the
# paper's, costs 2.4x the step). Changing STEPS, SEEDS or VAL for an OUT
# that already holds runs is refused by the experiments (another OUT starts afresh), KEEP
# (docs/experiments/budget: in the tree).
#
# Across machines: runs/ and data/ are not in the tree, so each finished arm × seed's result.json,
# each experiment's experiment.json and, at its end, its tables and charts are copied into KEEP
# (every two minutes while an experiment runs, and when it stops); commit KEEP and a run on a
# fresh checkout restores them first, renders the data and the starts again (deterministic for
# their seeds) and trains only the arms that are left.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-target/release/stereodnn}
OUT=${OUT:-runs/exp43-started}
DATA=${DATA:-data/exp43}
TRAIN_COUNT=${TRAIN_COUNT:-1000}
STEPS=${STEPS:-2000}
LR=${LR:-1e-4}
SEEDS=${SEEDS:-3}
VAL=${VAL:-32}
NICE=${NICE:-19}
EXPERIMENTS=${EXPERIMENTS:-mono-vs-stereo supervision architecture}
STEREO_PRESET=${STEREO_PRESET:-tiny}
KEEP=${KEEP:-docs/experiments/budget}
mkdir -p "$OUT" "$DATA"

log() { echo "$(date -u +%Y-%m-%dT%H:%M:%SZ) $*" | tee -a "$OUT/budget.log" >&2; }

# What is worth keeping of an experiment's output folder (no weights, no checkpoints, no logs; the
# first seed's predictions of the shown pair, from which the top-down picture is drawn).
kept_files() { # dir
    (cd "$1" && find . -type f \( -name result.json -o -name experiment.json -o -name results.json \
        -o -name table.md -o -name chart.png -o -name topdown.png -o -name topdown-prediction.npy \) \
        -not -path '*/checkpoints/*' | sort)
}
keep_sync() { # experiment: $OUT/$1 → $KEEP/$1
    local src="$OUT/$1" dst="$KEEP/$1" f
    [ -d "$src" ] || return 0
    kept_files "$src" | while read -r f; do
        if ! cmp -s "$src/$f" "$dst/$f"; then
            mkdir -p "$dst/$(dirname "$f")"
            cp "$src/$f" "$dst/$f.part" && mv "$dst/$f.part" "$dst/$f"
        fi
    done
}
keep_restore() { # experiment: $KEEP/$1 → $OUT/$1, files the output folder lacks
    local src="$KEEP/$1" dst="$OUT/$1" f
    [ -d "$src" ] || return 0
    kept_files "$src" | while read -r f; do
        if [ ! -e "$dst/$f" ]; then
            mkdir -p "$dst/$(dirname "$f")"
            cp "$src/$f" "$dst/$f"
        fi
    done
}

# The child runs in the background so that a signal to this script reaches the trap at once
# (bash waits for a foreground child before running traps) and is passed on to the child.
child=""
syncer=""
exp=""
on_signal() {
    if [ -n "$child" ]; then
        log "stopping (pid $child finishes its step and writes a checkpoint)"
        kill -TERM "$child" 2>/dev/null || true
        wait "$child" || true
    fi
    if [ -n "$syncer" ]; then
        kill "$syncer" 2>/dev/null || true
        keep_sync "$exp"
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
synth() { # name count seed [scene options]: the realistic scenes unless options are given
    local dir="$DATA/$1" count=$2 seed=$3
    shift 3
    if [ -f "$dir/.complete" ]; then
        return
    fi
    local opts=("$@")
    [ ${#opts[@]} -gt 0 ] || opts=("${SCENES[@]}")
    log "rendering $dir ($count pairs, seed $seed)"
    run nice -n "$NICE" "$BIN" synth --out "$dir" --count "$count" --seed "$seed" "${opts[@]}" --quiet \
        >>"$OUT/synth.log" 2>&1
    touch "$dir/.complete"
}
synth train "$TRAIN_COUNT" 4300
synth val 64 9430

# The common starts (docs/EXPERIMENTS.md, "Starts"): from random weights the networks do not learn
# to match at D = 64 within the arms' steps, so every arm of a network begins at the end of the
# shipped tiny recipe's first three stages, run with that network: random dots at D = 16 with a
# correlation volume (1500 steps), the network's own cost volume from it (1500), near/far scenes
# at 96×48, D = 16 (3000), all on dense truth. The mono network gets the third stage's data,
# loss and steps (random dots carry no monocular cue). Minutes per network on two cores.
synth start-dots 2000 1 --random-dots --width 96 --height 48
synth start-train 2000 500 --width 96 --height 48 --max-disp 16 --near-fraction 0.5
synth start-val 64 9500 --width 96 --height 48 --max-disp 16 --near-fraction 0.5
stage() { # dir config [--set ...]: one stage, resumed when it has checkpoints, skipped when done
    local dir=$1 config=$2
    shift 2
    if [ -f "$dir/.complete" ]; then
        return
    fi
    log "start stage $dir"
    if [ -d "$dir/checkpoints" ]; then
        run nice -n "$NICE" "$BIN" train --resume "$dir" --quiet >>"$OUT/start.log" 2>&1
    else
        run nice -n "$NICE" "$BIN" train --config "$config" --out "$dir" "$@" --quiet >>"$OUT/start.log" 2>&1
    fi
    touch "$dir/.complete"
}
STARTS=()
start_of() { # preset: leaves its start in STARTS
    local p=$1 d="$OUT/start/$1" c=configs/curriculum/tiny
    local on=(--set "model.preset=\"$p\"")
    stage "$d/1" "$c-1-dots-correlation.toml" "${on[@]}" --set "data.train.path=\"$DATA/start-dots\""
    local from="$d/1/best.safetensors"
    if [ "$p" != correlation ]; then
        stage "$d/2" "$c-2-dots-concat.toml" "${on[@]}" --set "data.train.path=\"$DATA/start-dots\"" \
            --set "model.init_weights=\"$from\""
        from="$d/2/best.safetensors"
    fi
    stage "$d/3" "$c-3-synth-small.toml" "${on[@]}" --set "model.init_weights=\"$from\"" \
        --set "data.train.path=\"$DATA/start-train\"" --set "data.val.path=\"$DATA/start-val\""
    STARTS+=(--start "$p=$d/3/best.safetensors")
}
mono_start() {
    local d="$OUT/start/mono"
    if [ ! -f "$d/.complete" ]; then
        log "start of the mono network"
        run nice -n "$NICE" "$BIN" experiment mono-vs-stereo --only mono/lidar+photo --data "$DATA/start-train" \
            --val-data "$DATA/start-val" --layout synth --val 16 --crop 96x48 --max-disp 16 --steps 3000 \
            --lr 1e-4 --supervision dense --seed 7 --keep-weights --quiet --out "$d" >>"$OUT/start.log" 2>&1
        touch "$d/.complete"
    fi
    STARTS+=(--start "mono=$(find "$d/runs" -name mono.bpk | sort | tail -n 1)")
}

# OpenCV's SGBM on the real pairs (Python only): once, when the virtual environment has OpenCV.
SGBM=()
if [ ! -f "$OUT/sgbm.json" ] && [ -f "$KEEP/sgbm.json" ]; then
    cp "$KEEP/sgbm.json" "$OUT/sgbm.json"
fi
if [ ! -f "$OUT/sgbm.json" ] && .venv/bin/python -c "import cv2" 2>/dev/null; then
    log "SGBM on the real pairs (scripts/real_validation.py)"
    if run .venv/bin/python scripts/real_validation.py --bin "$BIN" --json "$OUT/sgbm.json.part" \
        >>"$OUT/sgbm.log" 2>&1; then
        mv "$OUT/sgbm.json.part" "$OUT/sgbm.json"
        mkdir -p "$KEEP"
        cp "$OUT/sgbm.json" "$KEEP/sgbm.json"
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
    STARTS=()
    case $exp in
        mono-vs-stereo) mono_start; start_of "$STEREO_PRESET" ;;
        supervision) mono_start; for p in no-bottleneck correlation baseline; do start_of $p; done ;;
        architecture) for p in baseline ml-argmax correlation small single-tower no-bottleneck tiny; do start_of $p; done ;;
    esac
    keep_restore "$exp"
    (while sleep 120; do keep_sync "$exp"; done) &
    syncer=$!
    run nice -n "$NICE" "$BIN" experiment "$exp" --data "$DATA/train" --val-data "$DATA/val" \
        --layout synth --val "$VAL" --crop 256x128 --max-disp 64 --steps "$STEPS" --lr "$LR" --seeds "$SEEDS" \
        --seed 42 --preset "$preset" --real-validation "${SGBM[@]}" "${STARTS[@]}" --out "$OUT/$exp" --quiet \
        >>"$OUT/$exp.log" 2>&1 || rc=$?
    kill "$syncer" 2>/dev/null || true
    syncer=""
    keep_sync "$exp"
    if [ "$rc" -ne 0 ]; then
        log "experiment $exp: exit $rc, see the end of $OUT/$exp.log; rerun $0 to continue"
        exit "$rc"
    fi
    log "experiment $exp: done, $OUT/$exp/table.md"
done
