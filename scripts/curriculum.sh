#!/usr/bin/env bash
# Trains a shipped model from nothing: the recipe of configs/curriculum/ for one preset, stage after
# stage in the order of their numbers (small-1, small-2, …, small-31; tiny-1, …, tiny-4c).
#
#   bash scripts/curriculum.sh small|tiny [FIRST_STAGE]     # e.g. small 12: from stage 12 on
#
# Each stage starts from a file an earlier stage wrote (its `init_weights`: the earlier run's
# best.safetensors or its last checkpoint, runs/<stage>/checkpoints/step-N/weights.safetensors);
# crates/stereodnn-train/tests/configs.rs checks that every such path is produced in this order.
# The data folders a stage needs are made first, by the `stereodnn synth` commands in its
# header, when missing. A stage whose run folder already has checkpoints is resumed; a finished one
# ends at once on resume. At the end the shipped file is written:
#   small: runs/small-synth-v22.safetensors, the mean of the ends of stages 30 and 31;
#   tiny:  runs/tiny-synth-v6.safetensors, the end of stage 4c.
# STEREODNN_BIN picks another binary (default target/release/stereodnn). Days on a 2-core CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
preset=${1:?usage: scripts/curriculum.sh small|tiny [FIRST_STAGE]}
first=${2:-0}
case $preset in small | tiny) ;; *) echo "curriculum.sh: preset is small or tiny, not $preset" >&2; exit 2 ;; esac
bin=${STEREODNN_BIN:-target/release/stereodnn}
[ -x "$bin" ] || cargo build --release -q -p stereodnn
# The stages in order: the number after the preset, then any letter (4, 4b, 4c).
stages=$(for c in configs/curriculum/"$preset"-*.toml; do
    s=$(basename "$c" .toml); n=${s#"$preset"-}; n=${n%%-*}
    printf '%d %s %s\n' "${n%%[a-z]*}" "$n" "$c"
done | sort -k1,1n -k2,2 | awk '{print $1, $3}')
while read -r number config; do
    (( number >= first )) || continue
    # The data first: every `#   stereodnn synth ... --out DIR ...` line of the header.
    sed -n 's/^#   stereodnn synth \(.*\)$/\1/p' "$config" | while read -r args; do
        dir=$(sed -n 's/.*--out \([^ ]*\).*/\1/p' <<<"$args")
        [ -d "$dir" ] || "$bin" synth $args
    done
    out=$(sed -n 's/^out *= *"\([^"]*\)".*/\1/p' "$config")
    if [ -d "$out/checkpoints" ]; then
        "$bin" train --resume "$out" --quiet
    else
        "$bin" train --config "$config" --quiet
    fi
done <<<"$stages"
end() { ls -d "runs/$1"/checkpoints/step-* | sort | tail -1; }
case $preset in
small)
    "$bin" average --out runs/small-synth-v22.safetensors \
        "$(end small-30-blades13)/weights.safetensors" "$(end small-31-blades14)/weights.safetensors"
    echo "runs/small-synth-v22.safetensors" ;;
tiny)
    cp "$(end tiny-4c-anneal)/weights.safetensors" runs/tiny-synth-v6.safetensors
    echo "runs/tiny-synth-v6.safetensors" ;;
esac
