#!/usr/bin/env bash
# Runs the staged curriculum of configs/curriculum/ for one preset (tiny or small), stage after
# stage, resuming a stage whose run folder already has checkpoints; each stage starts from the
# previous stage's runs/<preset>-<stage>/best.safetensors (see the configs). A stage without a run
# folder starts from its snapshot in models/wip/<stage>/ when there is one (scripts/snapshot_runs.sh),
# and a stage whose predecessor has only a snapshot starts from that snapshot.
#   bash scripts/curriculum.sh small [FIRST_STAGE]      # e.g. 5 to run only stage 5 on
# STEREODNN_BIN picks another binary (default target/release/stereodnn).
# The data folders named in the configs' headers must exist (stereodnn synth ...).
set -euo pipefail
cd "$(dirname "$0")/.."
preset=${1:?usage: scripts/curriculum.sh tiny|small [first stage 1-9]}
first=${2:-1}
bin=${STEREODNN_BIN:-target/release/stereodnn}
[ -x "$bin" ] || cargo build --release -q -p stereodnn
# The stage list is read again after each stage, so a stage config added while an earlier stage
# trains (days, on a CPU) is run too.
ran=" "
while true; do
    config=
    for c in configs/curriculum/"$preset"-[1-9]-*.toml; do
        s=$(basename "$c" .toml)
        [ "${s#"$preset"-}" \< "$first" ] && continue
        case $ran in *" $s "*) continue ;; esac
        config=$c stage=$s
        break
    done
    [ -n "$config" ] || break
    ran="$ran$stage "
    if [ -d "runs/$stage/checkpoints" ]; then
        "$bin" train --resume "runs/$stage"
        continue
    fi
    # No run folder: start from this stage's snapshot, else from the predecessor's snapshot where
    # the predecessor's run folder is gone too.
    snapshot=models/wip/$stage/weights.safetensors
    if [ ! -f "$snapshot" ]; then
        init=$(sed -n 's/^init_weights *= *"\([^"]*\)".*/\1/p' "$config")
        snapshot=models/wip/$(basename "$(dirname "$init")")/weights.safetensors
        { [ -n "$init" ] && [ ! -f "$init" ] && [ -f "$snapshot" ]; } || snapshot=
    fi
    if [ -n "$snapshot" ]; then
        "$bin" train --config "$config" --set "model.init_weights=\"$snapshot\""
    else
        "$bin" train --config "$config"
    fi
done
