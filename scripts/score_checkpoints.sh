#!/usr/bin/env bash
# Scores a training run's checkpoints on the bundled Aloe pair while it trains.
#
#   bash scripts/score_checkpoints.sh RUN [EVERY] [HELDOUT_EVERY]
#
# Every checkpoint whose step is a multiple of EVERY (default 500) or the run's last step is copied
# out of runs/RUN/checkpoints (the trainer keeps only the last few) and scored
# with `stereodnn demo`; with HELDOUT_EVERY, steps that are multiples of it (and the last) are
# also scored with `stereodnn eval` on data/synth-test-mix. One line per step
# goes to runs/RUN/aloe.tsv. Why: the run's 16-pair validation set and Aloe
# disagree at the level we now train at, so a checkpoint to embed is chosen by
# both, and `best.safetensors` only follows the validation set. It stops once the run's last
# step is scored. Scores use the commands' default readout and refinement (the peak readout and
# the weighted-median refinement).
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: score_checkpoints.sh RUN [EVERY] [HELDOUT_EVERY]}
every=${2:-500}
heldout_every=${3:-0}
bin=${STEREODNN_BIN:-target/release/stereodnn}
dir=runs/$run
keep=$dir/scored
table=$dir/aloe.tsv
while true; do
  # The run's last step is scored too: it is the one a curriculum embeds, and run.steps need not
  # be a multiple of EVERY. Read once per pass: a resume with --set run.steps rewrites it.
  last=$(awk '$1 == "steps" && $2 == "=" {print $3; exit}' "$dir/config.toml" 2>/dev/null || true)
  last=${last:-0}
  # A step that is not a checkpoint is never there to score: refuse such an EVERY instead of
  # silently scoring only the common multiples.
  ck_every=$(awk '$1 == "checkpoint_every" && $2 == "=" {print $3; exit}' "$dir/config.toml" 2>/dev/null || true)
  for n in "$every" "$heldout_every"; do
    if (( ${ck_every:-0} > 0 && n > 0 && n % ck_every != 0 )); then
      echo "score_checkpoints.sh: $n is not a multiple of the run's checkpoint_every ($ck_every)" >&2
      exit 2
    fi
  done
  for ck in "$dir"/checkpoints/step-*; do
    [ -f "$ck/weights.safetensors" ] || continue
    step=$((10#${ck##*step-}))
    (( step % every == 0 || step == last )) || continue
    # Nothing is written into the run folder before the trainer has made it: a folder that
    # exists would make the trainer refuse a fresh start.
    mkdir -p "$keep"
    [ -f "$table" ] || printf 'step\taloe_d1_pct\taloe_bad2_pct\taloe_epe_px\theldout_d1_pct\theldout_epe_px\n' > "$table"
    grep -q "^$step	" "$table" && continue
    # The trainer writes a checkpoint folder in one rename, but may delete it
    # again soon: copy first, then score the copy.
    weights=$keep/step-$step.safetensors
    cp "$ck/weights.safetensors" "$weights.tmp" 2>/dev/null || continue
    mv "$weights.tmp" "$weights"
    demo=$(nice "$bin" demo --model "$weights" --out "$keep/demo-$step" 2>&1)
    d1=$(awk '$1 == "D1-all" {print $2}' <<<"$demo")
    bad2=$(awk '$1 == "bad-2" {print $2}' <<<"$demo")
    epe=$(awk '$1 == "EPE" {print $2}' <<<"$demo")
    hd1=-; hepe=-
    if (( heldout_every > 0 && (step % heldout_every == 0 || step == last) )) && [ -d data/synth-test-mix ]; then
      ev=$(nice "$bin" eval --dataset synthetic --root data/synth-test-mix --model "$weights" \
        --out "$keep/heldout-$step" --quiet 2>&1 || true)
      # The row under "all pixels:" after its header: model EPE bad-1 bad-3 D1-all …
      row=$(awk '/^all pixels:/{getline; getline; print; exit}' <<<"$ev")
      hepe=$(awk '{print $2}' <<<"$row"); hd1=$(awk '{print $5}' <<<"$row")
    fi
    printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$step" "${d1:--}" "${bad2:--}" "${epe:--}" "$hd1" "$hepe" >> "$table"
  done
  # Done once the run's last step is scored: nothing after it will come.
  if (( last > 0 )) && [ -f "$table" ] && grep -q "^$last	" "$table"; then
    exit 0
  fi
  sleep 60
done
