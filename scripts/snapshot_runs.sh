#!/usr/bin/env bash
# Copies the best weights of curriculum runs into models/wip/<stage>/ (tracked by git), so a
# long CPU run survives the loss of runs/ (ignored, and lost when this machine is reset):
#   bash scripts/snapshot_runs.sh small-4-full [tiny-4-full ...]
# Each folder gets weights.safetensors (the run's best.safetensors), best.json (its step and
# validation), config.toml, val.jsonl (the validation lines of train.jsonl) and a line more in
# history.tsv. Later stages of
# scripts/curriculum.sh start from a snapshot when their run folder is missing. Commit only the
# stage(s) still training; a finished model goes to models/<name>/ with its full log instead.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || { echo "usage: scripts/snapshot_runs.sh STAGE [STAGE ...]" >&2; exit 2; }
for stage in "$@"; do
    run=runs/$stage
    [ -f "$run/best.safetensors" ] || { echo "$run/best.safetensors: missing (no validation yet?)" >&2; exit 2; }
    dest=models/wip/$stage
    mkdir -p "$dest"
    # Copy to temporaries first: a snapshot is never half-written.
    cp "$run/best.safetensors" "$dest/weights.safetensors.tmp"
    cp "$run/best.json" "$dest/best.json.tmp"
    cp "$run/config.toml" "$dest/config.toml.tmp"
    grep '"kind":"val"' "$run/train.jsonl" > "$dest/val.jsonl.tmp" || true
    for f in weights.safetensors best.json config.toml val.jsonl; do mv "$dest/$f.tmp" "$dest/$f"; done
    # A run continued from a snapshot counts its steps from 0 again: history.tsv keeps the chain.
    init=$(sed -n 's/^init_weights *= *"\([^"]*\)".*/\1/p' "$dest/config.toml")
    step=$(grep -o '"step": *[0-9]*' "$dest/best.json" | grep -o '[0-9]*$')
    d1=$(grep -o '"d1_pct": *[0-9.]*' "$dest/best.json" | grep -o '[0-9.]*$')
    epe=$(grep -o '"epe_px": *[0-9.]*' "$dest/best.json" | grep -o '[0-9.]*$')
    [ -f "$dest/history.tsv" ] || printf 'date\tbest_step\tval_d1_pct\tval_epe_px\tstarted_from\n' > "$dest/history.tsv"
    printf '%s\t%s\t%.2f\t%.3f\t%s\n' "$(date -u +%Y-%m-%dT%H:%MZ)" "$step" "$d1" "$epe" "$init" >> "$dest/history.tsv"
    printf "%s: step %s, val D1 %.2f %%, EPE %.3f px\n" "$dest" "$step" "$d1" "$epe"
done
