#!/bin/bash
# The paper's studies on our suite, in the order they are run (docs/study.md): the main table
# (seed 0 of every method, the single-skill ceilings, seed 1), then the ablation and the
# replay comparison. Every command resumes, and a run already complete is skipped, so this
# script continues where the last session stopped:
#
#   nohup scripts/study.sh > runs/study.log 2>&1 &
#   scripts/study.sh --list          # the commands, nothing run
#   scripts/study.sh --publish       # copy the runs' results so far to docs/results/study/ (mid-run too)
#
# On a fresh machine it first copies the committed run folders and the evaluation cache
# (docs/results/study/) back under runs/study/. Results are published by copying each run
# folder back to docs/results/study/ as it ends (see docs/study.md, "What to keep").
set -uo pipefail
cd "$(dirname "$0")/.."

MAIN="imanip run recipes/main_table.py --eval-cache runs/study/eval_cache --resume"
STEP="--steps 800 --lr 1e-3 --batch-size 4 --no-augment --warmup-steps 200 --keyframe-share 0.5 --arrival-radius 0.03"
commands=()
for m in adapters finetune tib imanip joint; do
  commands+=("$MAIN --set methods=$m --set seeds=0 --out runs/study/main_$m")
done
NEW=slide_block,put_in_drawer,drag_stick,push_buttons,stack_blocks
# the new skills before any training on them: the base policy on the evaluation seeds (is a new skill learned?)
commands+=("[ -f docs/results/study/zero_shot.json ] || { imanip eval docs/results/policies/base5.pt --skills $NEW \
--episodes 25 --json > docs/results/study/zero_shot.json.part && mv docs/results/study/zero_shot.json.part \
docs/results/study/zero_shot.json; }")
for s in ${NEW//,/ }; do
  # the new skills' ceilings: each alone, from scratch, on the protocol's 20 demos, the same steps
  commands+=("[ -f docs/results/study/ceilings/$s.json ] || { imanip train --data runs/data/${s}_20demos_seed0 \
--out runs/study/ceilings/$s $STEP --seed 0 --overwrite --json > docs/results/study/ceilings/train/$s.json && \
imanip eval runs/study/ceilings/$s/policy.pt --skills $s --episodes 25 --json > docs/results/study/ceilings/$s.json.part \
&& mv docs/results/study/ceilings/$s.json.part docs/results/study/ceilings/$s.json; }")
done
for m in adapters finetune tib imanip joint; do
  commands+=("$MAIN --set methods=$m --set seeds=0,1 --out runs/study/main_$m")
done
commands+=("imanip run recipes/ablation.py --set seeds=0,1 --out runs/study/ablation --eval-cache runs/study/eval_cache --resume")
commands+=("imanip run recipes/replay_methods.py --set seeds=0,1 --out runs/study/replay --eval-cache runs/study/eval_cache --resume")

if [ "${1:-}" = "--list" ]; then
  printf '%s\n' "${commands[@]}"
  exit 0
fi

source .venv/bin/activate
# a run folder and where it is published: runs/study/main_<m>/<m>_seed<k> -> docs/results/study/main/<m>_seed<k>,
# runs/study/ablation/<m>_seed<k> -> .../ablation/<m>_seed<k>, runs/study/replay/<row>/imanip_seed<k> -> .../replay/<row>/...
published_of() {
  case "$1" in
    runs/study/main_*) echo "docs/results/study/main/$(basename "$1")" ;;
    *) echo "docs/results/study/${1#runs/study/}" ;;
  esac
}
run_of() {
  case "$1" in
    docs/results/study/main/*) name=$(basename "$1"); echo "runs/study/main_${name%_seed*}/$name" ;;
    *) echo "runs/study/${1#docs/results/study/}" ;;
  esac
}
complete() {  # the run's sidecar names every stage of its scenario as completed
  python -c "import json, re, sys; d = json.load(open(sys.argv[1])); \
k = re.fullmatch(r'B\d+-(\d+)N\d+', d['scenario']).group(1); sys.exit(0 if d['completed'] >= 1 + int(k) else 1)" \
    "$1/run.json" 2>/dev/null
}
run_folders() { ls -d runs/study/main_*/*_seed* runs/study/ablation/*_seed* runs/study/replay/*/*_seed* 2>/dev/null; }
publish() {  # each run folder's results beside the repository's (commit them)
  for run in $(run_folders); do
    [ -f "$run/results.json" ] || continue
    dest=$(published_of "$run")
    mkdir -p "$dest"
    for f in results.json probe.jsonl run.json report.md config.json plots; do
      [ -e "$run/$f" ] && cp -r "$run/$f" "$dest/"
    done
    rm -rf "$dest"/memory_*
    if complete "$run"; then
      # a finished run resumes as complete from its sidecar: its weights (10 MB) stay out, and an
      # unfinished stage's checkpoint published before must go (a fresh machine would resume from it)
      rm -f "$dest/run.pt"
    else
      # an unfinished one needs its checkpoint and the replay memory it names, only the latest
      cp "$run/run.pt" "$dest/" 2>/dev/null
      latest=$(ls -d "$run"/memory_* 2>/dev/null | sort -V | tail -1)
      [ -n "$latest" ] && cp -r "$latest" "$dest/"
    fi
  done
  cp -r runs/study/eval_cache/. docs/results/study/eval_cache/
}
if [ "${1:-}" = "--publish" ]; then
  publish
  exit 0
fi

mkdir -p runs/study/eval_cache docs/results/study/ceilings/train
cp -rn docs/results/study/eval_cache/. runs/study/eval_cache/ 2>/dev/null
# on a fresh machine: the committed run folders back where the commands resume them
for published in $(ls -d docs/results/study/main/*_seed* docs/results/study/ablation/*_seed* \
                   docs/results/study/replay/*/*_seed* 2>/dev/null); do
  run=$(run_of "$published")
  [ -e "$run/run.pt" ] || [ -e "$run/results.json" ] || { mkdir -p "$run" && cp -r "$published/." "$run/"; }
done
# the demos are recorded into runs/data by the first run that needs them (seeded: the same demos)
for c in "${commands[@]}"; do
  echo "=== $(date -u +%FT%TZ) START $c"
  bash -c "$c"
  rc=$?
  publish
  echo "=== $(date -u +%FT%TZ) END rc=$rc $c"
done
