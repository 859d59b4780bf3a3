#!/usr/bin/env bash
# Runs the staged curriculum of configs/curriculum/ for one preset (tiny or small), stage after
# stage, resuming a stage whose run folder already has checkpoints; each stage starts from the
# previous stage's runs/<preset>-<stage>/best.safetensors (see the configs).
#   bash scripts/curriculum.sh small [FIRST_STAGE]      # e.g. 5 to run only stage 5 on
# The data folders named in the configs' headers must exist (stereodnn synth ...).
set -euo pipefail
cd "$(dirname "$0")/.."
preset=${1:?usage: scripts/curriculum.sh tiny|small [first stage 1-9]}
first=${2:-1}
bin=target/release/stereodnn
[ -x "$bin" ] || cargo build --release -q -p stereodnn
for config in configs/curriculum/"$preset"-[1-9]-*.toml; do
    stage=$(basename "$config" .toml)
    [ "${stage#"$preset"-}" \< "$first" ] && continue
    if [ -d "runs/$stage/checkpoints" ]; then
        "$bin" train --resume "runs/$stage"
    else
        "$bin" train --config "$config"
    fi
done
