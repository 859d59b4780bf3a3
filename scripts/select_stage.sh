#!/usr/bin/env bash
# Applies the synthetic model-selection rule (docs/TRAINING.md) to a finished curriculum stage.
#
#   bash scripts/select_stage.sh RUN DEFAULT_WEIGHTS
#
# RUN is a run directory (runs/small-24-blades7); DEFAULT_WEIGHTS the model it must beat (the
# embedded default's file, models/small-synth-v22/weights.safetensors). Candidates, all fixed here
# before anything is scored:
#   - the stage's pick: its last step, unless the mean of its kept checkpoints is better on
#     synth-val by at least 0.1 points of D1-all;
#   - the cross-stage mean: the default and the last step averaged (`stereodnn average`), the
#     averaging that made v14 and v15;
#   - with ENDS (a space-separated list of weights files: the ends of the earlier stages of this
#     trajectory, each stage started from the one before), the mean of those and the last step,
#     equally weighted: weight averaging along the trajectory (SWA), each end taken where its
#     stage's learning rate had decayed.
# Each is scored with the commands' defaults (peak readout, weighted-median refinement) on
# data/synth-val (64 pairs: the selection set), data/synth-test-mix (200 held-out pairs) and the
# bundled Aloe pair, beside the default itself on the same build (D1-all with noc and EPE, Aloe with
# bad-2 and EPE). A candidate qualifies when its
# D1-all beats the default's on all three; of those, the best on synth-val is named. Nothing is
# copied or embedded: the table and the verdict go to stdout, the averaged files to OUT (default
# runs/RUN/select). VAL and TEST name other synthetic sets (defaults above), STEREODNN_BIN another
# build. Scores are kept in CACHE (default runs/select-cache), one file per weights file, build and
# set, each named by their sha256s, so that with the same build a default already scored (as the
# last stage's candidate, or as the default of a stage before) is not scored again. Embedding a
# default rebuilds the binary; keep a copy of one build as STEREODNN_BIN across stages (`eval
# --model FILE` does not use the embedded weights) for the cache to serve.
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:?usage: select_stage.sh RUN DEFAULT_WEIGHTS}
default=${2:?usage: select_stage.sh RUN DEFAULT_WEIGHTS}
bin=${STEREODNN_BIN:-target/release/stereodnn}
out=${OUT:-$run/select}
[ -x "$bin" ] || { echo "select_stage.sh: no $bin (cargo build --release -p stereodnn)" >&2; exit 2; }
[ -f "$default" ] || { echo "select_stage.sh: no default weights file $default" >&2; exit 2; }
val_set=${VAL:-data/synth-val}
test_set=${TEST:-data/synth-test-mix}
last=$(ls -d "$run"/checkpoints/step-* 2>/dev/null | sort | tail -1 || true)
[ -n "$last" ] && [ -f "$last/weights.safetensors" ] || {
  echo "select_stage.sh: $run has no checkpoint with weights" >&2
  exit 2
}
for d in "$val_set" "$test_set"; do
  [ -d "$d" ] || { echo "select_stage.sh: $d is missing (its synth command is in the stage configs' headers)" >&2; exit 2; }
done
mkdir -p "$out"
step=$(basename "$last")

# "MODEL D1-all noc-D1 EPE" per model of one `eval` run over a synthetic set with several models
# (each named by its file's stem): the rows of the tables under "non-occluded pixels:" and "all
# pixels:".
val_table() {
  local root=$1 args=()
  shift
  for m in "$@"; do args+=(--model "$m"); done
  "$bin" eval --dataset synthetic --root "$root" "${args[@]}" --quiet 2>/dev/null | awk '
    /^non-occluded pixels:/ {part = "noc"; next}
    /^all pixels:/ {part = "all"; next}
    NF != 7 || $1 == "model" {next}
    part == "noc" {noc[$1] = $5}
    part == "all" {print $1, $5, noc[$1], $2}'
}
# "D1-all bad-2 EPE" of the bundled Aloe pair, from demo's summary.
aloe_scores() {
  "$bin" demo --model "$1" --out "$out/demo-$(echo "$1" | tr '/.' '__')" 2>/dev/null |
    awk '$1 == "D1-all" {d1 = $2} $1 == "bad-2" {bad2 = $2} $1 == "EPE" {print d1, bad2, $2; exit}'
}
cache=${CACHE:-runs/select-cache}
mkdir -p "$cache"
sha() { sha256sum "$1" | cut -c1-16; }
bin_sha=$(sha "$bin")
# The cache file of weights file $1 on set $2 (a synthetic set's folder, or "aloe"): the set is
# named by its synth.json, which holds its seed and settings.
cache_file() {
  local set_sha=aloe
  [ "$2" = aloe ] || set_sha=$(sha "$2/synth.json")
  echo "$cache/$(sha "$(realpath "$1")")-$bin_sha-$set_sha"
}
# Writes line $2 to cache file $1 whole or not at all (an interrupted run leaves no short entry);
# fails on an empty line (a command that printed no scores), so nothing empty is kept.
keep() { [ -n "$2" ] && echo "$2" > "$1.part" && mv "$1.part" "$1"; }
# val_table's rows for the files given, each scored once per build and set.
scored_table() {
  local root=$1 f todo=()
  shift
  for f in "$@"; do
    if [ -s "$(cache_file "$f" "$root")" ]; then
      echo "$(basename "${f%.safetensors}") $(cat "$(cache_file "$f" "$root")")"
    else
      todo+=("$f")
    fi
  done
  [ ${#todo[@]} -gt 0 ] || return 0
  while read -r name scores; do
    for f in "${todo[@]}"; do
      [ "$(basename "${f%.safetensors}")" = "$name" ] && keep "$(cache_file "$f" "$root")" "$scores"
    done
    echo "$name $scores"
  done < <(val_table "$root" "${todo[@]}")
}
# aloe_scores, once per build.
scored_aloe() {
  local c
  c=$(cache_file "$1" aloe)
  [ -s "$c" ] || keep "$c" "$(aloe_scores "$1")"
  cat "$c"
}
d1() { echo "${1%% *}"; }
show_val() { read -r a b c <<< "$1"; echo "$a ($b) / $c"; }
show_aloe() { read -r a b c <<< "$1"; echo "$a / $b / $c"; }
better() { awk -v a="$1" -v b="$2" 'BEGIN {exit !(a < b)}'; }

"$bin" average --out "$out/kept-mean.safetensors" "$run" > /dev/null
"$bin" average --out "$out/cross-mean.safetensors" "$default" "$last/weights.safetensors" > /dev/null
ends=()
if [ -n "${ENDS:-}" ]; then
  read -r -a ends <<< "$ENDS"
  for f in "${ends[@]}"; do
    [ -f "$f" ] || { echo "select_stage.sh: no stage-end weights file $f (ENDS)" >&2; exit 2; }
  done
  "$bin" average --out "$out/ends-mean.safetensors" "${ends[@]}" "$last/weights.safetensors" > /dev/null
fi
# Every candidate's file stem in $out; kept-mean comes first, as the held-out set scores the stage's
# pick in its place ("${candidates[@]:1}" below).
candidates=(kept-mean cross-mean)
[ ${#ends[@]} -gt 0 ] && candidates+=(ends-mean)
# Distinct file stems, so that eval's rows tell the models apart (both may be weights.safetensors).
ln -sf "$(realpath "$default")" "$out/default.safetensors"
ln -sf "$(realpath "$last/weights.safetensors")" "$out/last.safetensors"
declare -A val test
# The file a stem in $out stands for, as the verdict names it.
path_of() { if [ "$1" = last ]; then echo "$last/weights.safetensors"; else echo "$out/$1.safetensors"; fi; }
# The files of the stems given, in $out.
files=()
stems() { files=(); for stem in "$@"; do files+=("$out/$stem.safetensors"); done; }
stems default last "${candidates[@]}"
while read -r name scores; do val[$name]=$scores; done < <(scored_table "$val_set" "${files[@]}")
pick=last
if awk -v k="$(d1 "${val[kept-mean]}")" -v l="$(d1 "${val[last]}")" 'BEGIN {exit !(k <= l - 0.1)}'; then
  pick=kept-mean
fi
echo "synth-val D1-all: $step $(d1 "${val[last]}") %, mean of the kept checkpoints $(d1 "${val[kept-mean]}") %; the stage's pick: $(path_of "$pick")"
echo "D1-all % (noc) / EPE px on the synthetic sets; D1-all % / bad-2 % / EPE px on Aloe"
stems default "$pick" "${candidates[@]:1}"
while read -r name scores; do test[$name]=$scores; done < <(scored_table "$test_set" "${files[@]}")

row() { printf '%-42s %-22s %-22s %s\n' "$@"; }
row model synth-val held-out Aloe
def_aloe=$(scored_aloe "$default")
row "default $(basename "$(dirname "$default")")" "$(show_val "${val[default]}")" "$(show_val "${test[default]}")" "$(show_aloe "$def_aloe")"
best=""
best_val=""
# One candidate: its name in the table and its file's stem in $out.
judge() {
  local name=$1 stem=$2 c_aloe
  c_aloe=$(scored_aloe "$out/$stem.safetensors")
  row "$name" "$(show_val "${val[$stem]}")" "$(show_val "${test[$stem]}")" "$(show_aloe "$c_aloe")"
  if better "$(d1 "${val[$stem]}")" "$(d1 "${val[default]}")" && better "$(d1 "${test[$stem]}")" "$(d1 "${test[default]}")" &&
    better "$(d1 "$c_aloe")" "$(d1 "$def_aloe")"; then
    if [ -z "$best" ] || better "$(d1 "${val[$stem]}")" "$best_val"; then
      best=$(path_of "$stem")
      best_val=$(d1 "${val[$stem]}")
    fi
  fi
}
judge "pick ($step or the kept mean)" "$pick"
judge "cross-stage mean" cross-mean
[ ${#ends[@]} -gt 0 ] && judge "mean of ${#ends[@]} earlier ends and $step" ends-mean
if [ -n "$best" ]; then
  echo "verdict: $best beats the default on all three sets"
else
  echo "verdict: no candidate beats the default on all three sets; keep it"
fi
