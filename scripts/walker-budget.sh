#!/usr/bin/env bash
# How a walker_walk agent's 100-episode result grows with its training budget (issue #14: where the
# paper's numbers are out of reach at the `cpu` budget, show how the results grow with the budget).
#
# Takes an agent that scripts/walker.sh trained (its pipeline record names the run), copies it to
# runs/walker-budget/<algo>-<dataset>-seed<N> (the pipeline's run is left as it is), and extends the copy
# to each total of UPDATES in turn: `agent train --resume` with a larger `agent.iterations` continues
# Algorithm 1 from the checkpoint, each iteration drawing from its own streams, so the extended run
# equals one configured with the longer length from the start. After each length, the 100-episode
# evaluation of `lodac eval` (the same seed as the pipeline's), kept as eval-<updates>/ in the copy.
# Resumable: rerun the same command.
#
#   scripts/walker-budget.sh                                  # LODAC on medium to 40K and 60K updates
#   ALGO=lodac-neutral UPDATES="40000" scripts/walker-budget.sh
#   WM_STEPS=10000 scripts/walker-budget.sh                   # the world model's budget instead
#   DATASET=expert WM_STEPS=10000 SETS="lodac.bc_alpha=2.5" NAME=lodac-bc-2.5 scripts/walker-budget.sh
#   WM_STEPS=5000 WM_BATCH=16 scripts/walker-budget.sh        # a model of 16 x 16 frames per update
#   WM_STEPS=5000 WM_SEQ=32 scripts/walker-budget.sh          # 64 sequences of 32 frames
#
# SETS: extra `--set` values for the agent (space-separated key=value), and NAME the run's name in
# place of ALGO (so that runs with other settings do not share a folder). With WM_STEPS the pipeline's
# agent need not exist: the lengths are the preset's.
#
# With WM_STEPS, the dataset's world model is copied to runs/walker-budget/world-model-<dataset>-seed<N>-
# <steps> and extended to that many updates (`world-model train --resume` with a larger
# `world_model.steps`: the same as a run configured that long, each update drawing its own batch), and
# ALGO is trained afresh on the copy, into runs/walker-budget/<algo>-<dataset>-seed<N>-wm<steps>, to each
# length of UPDATES (default: the pipeline's agent length), with the same evaluations.
#
# With WM_BATCH as well, the model is trained from scratch to WM_STEPS updates of WM_BATCH sequences
# (`world_model.batch`; the preset's is 64 since session 28, 16 before), into runs/walker-budget/
# world-model-<dataset>-seed<N>-<steps>-b<batch>, and the agent into runs/walker-budget/<algo>-<dataset>-
# seed<N>-wm<steps>-b<batch>: the frames a model sees grow with its batch instead of its updates.
# WM_SEQ likewise sets the length of those sequences (`world_model.seq_len`; the preset's is 16),
# adding -l<seq> to both names.
#
# A summary table (updates, stochastic and deterministic mean / CVaR_0.7) is printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

LODAC=${LODAC:-target/release/lodac}
ALGO=${ALGO:-lodac}
DATASET=${DATASET:-medium}
SEED=${SEED:-0}
WM_STEPS=${WM_STEPS:-}
WM_BATCH=${WM_BATCH:-}
WM_SEQ=${WM_SEQ:-}
SETS=${SETS:-}
NAME=${NAME:-$ALGO}
[[ -z "$WM_BATCH$WM_SEQ" || -n "$WM_STEPS" ]] || { echo "walker-budget.sh: WM_BATCH and WM_SEQ need WM_STEPS (the new model's updates)" >&2; exit 1; }
record=runs/walker-logs/$DATASET-seed$SEED.json
[[ -f "$record" ]] || { echo "walker-budget.sh: no $record (run scripts/walker.sh for $DATASET first)" >&2; exit 1; }
stage_dir() {
  python3 -c 'import json,sys; print(next((s["dir"] for s in json.load(open(sys.argv[1]))["stages"] if s["stage"] == sys.argv[2]), ""))' "$record" "$1"
}
sets=(--set run.seed="$SEED" --set env.task=walker_walk)
for kv in $SETS; do sets+=(--set "$kv"); done
wm=$(stage_dir world_model)
[[ -n "$wm" ]] || { echo "walker-budget.sh: $record has no world model yet" >&2; exit 1; }
if [[ -n "$WM_STEPS" ]]; then
  # The agent's lengths, from the preset's resolved configuration.
  agent_config=$(mktemp)
  "$LODAC" config show --preset cpu "${sets[@]}" > "$agent_config"
else
  source_run=$(stage_dir "agent:$ALGO")
  [[ -f "$source_run/eval/report.json" ]] || { echo "walker-budget.sh: the pipeline's $ALGO (${source_run:-none}) is not evaluated yet" >&2; exit 1; }
  agent_config=$source_run/config.toml
fi
steps_per_iteration=$(python3 -c 'import sys,tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["agent"]["actor_critic_steps"])' "$agent_config")
base_iterations=$(python3 -c 'import sys,tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["agent"]["iterations"])' "$agent_config")
# Copies `$1` to `$2` once, through a temporary name, so a kill never leaves a half copy under `$2`.
copy_once() {
  [[ -d "$2" ]] && return
  mkdir -p "$(dirname "$2")"
  rm -rf "$2.tmp"  # a copy a kill interrupted
  cp -r "$1" "$2.tmp"
  mv "$2.tmp" "$2"
}
if [[ -n "$WM_STEPS" ]]; then
  UPDATES=${UPDATES:-$((base_iterations * steps_per_iteration))}
  wm_sets=(--set world_model.steps="$WM_STEPS")
  if [[ -n "$WM_BATCH$WM_SEQ" ]]; then
    # A model of another shape is trained from scratch, under a name that carries its shape.
    suffix=
    if [[ -n "$WM_BATCH" ]]; then suffix+=-b$WM_BATCH; wm_sets+=(--set world_model.batch="$WM_BATCH"); fi
    if [[ -n "$WM_SEQ" ]]; then suffix+=-l$WM_SEQ; wm_sets+=(--set world_model.seq_len="$WM_SEQ"); fi
    extended_wm=runs/walker-budget/world-model-$DATASET-seed$SEED-$WM_STEPS$suffix
  else
    suffix=
    extended_wm=runs/walker-budget/world-model-$DATASET-seed$SEED-$WM_STEPS
    copy_once "$wm" "$extended_wm"
    # The pipeline's stage record describes the shorter model (and its probes, if any, are made again).
    [[ -f "$extended_wm/done.json" ]] && rm -rf "$extended_wm/probe" "$extended_wm/done.json"
  fi
  # The probes run after the last update, so a model with its latent-BC probe is finished and is not
  # opened again: several agents can then train on it at once (a `--resume` would take its lock).
  if [[ ! -f "$extended_wm/probe/bc.json" ]]; then
    if [[ -f "$extended_wm/config.toml" ]]; then wm_resume=(--resume); else wm_resume=(); fi
    "$LODAC" world-model train --dataset "$(cat "$wm/dataset.txt")" --preset cpu --set run.seed="$SEED" \
      --set env.task=walker_walk "${wm_sets[@]}" --run-dir "$extended_wm" "${wm_resume[@]}" \
      2>&1 | tee -a "runs/walker-logs/budget-world-model-$DATASET-seed$SEED-$WM_STEPS$suffix.log"
  fi
  # The probes of docs/walker.md on the longer model, beside the shorter model's.
  for probe in actions position bc; do
    [[ -f "$extended_wm/probe/$probe.json" ]] || "$LODAC" probe "$probe" --world-model "$extended_wm" \
      2>&1 | tee -a "runs/walker-logs/budget-world-model-$DATASET-seed$SEED-$WM_STEPS$suffix.log"
  done
  wm=$extended_wm
  run=runs/walker-budget/$NAME-$DATASET-seed$SEED-wm$WM_STEPS$suffix
else
  UPDATES=${UPDATES:-"40000 60000"}
  run=runs/walker-budget/$NAME-$DATASET-seed$SEED
  if [[ ! -d "$run" ]]; then
    copy_once "$source_run" "$run.copy"
    mv "$run.copy/eval" "$run.copy/eval-$((base_iterations * steps_per_iteration))"
    mv "$run.copy" "$run"
  fi
fi
log=runs/walker-logs/budget-${run#runs/walker-budget/}.log
for total in $UPDATES; do
  (( total % steps_per_iteration == 0 )) || { echo "walker-budget.sh: $total is not a multiple of $steps_per_iteration" >&2; exit 1; }
  [[ -f "$run/eval-$total/report.json" ]] && continue
  # The algorithm's `[section]` name: lodac-neutral and lodac share `[lodac]`; only its length changes.
  if [[ -f "$run/config.toml" ]]; then resume=(--resume); else resume=(); fi
  "$LODAC" agent train --algo "$ALGO" --world-model "$wm" --preset cpu "${sets[@]}" \
    --set agent.iterations=$((total / steps_per_iteration)) \
    --run-dir "$run" "${resume[@]}" 2>&1 | tee -a "$log"
  rm -rf "$run/eval"
  "$LODAC" eval --run "$run" --episodes 100 --seed "$SEED" --no-gif 2>&1 | tee -a "$log"
  mv "$run/eval" "$run/eval-$total"
done
python3 - "$run" <<'PY'
import json, os, sys
run = sys.argv[1]
rows = []
for name in os.listdir(run):
    if name.startswith("eval-") and os.path.isfile(f"{run}/{name}/report.json"):
        r = {x["reward"]: x["summary"] for x in json.load(open(f"{run}/{name}/report.json"))["results"]}
        rows.append((int(name[5:]), r))
print(f"{run}: 100-episode evaluations by training length")
print(f"{'updates':>8}  {'stochastic mean':>15}  {'CVaR_0.7':>8}  {'deterministic mean':>18}  {'CVaR_0.7':>8}")
for u, r in sorted(rows):
    s, d = r["stochastic"], r["deterministic"]
    print(f"{u:>8}  {s['mean']:>15.1f}  {s['cvar_0_7']:>8.1f}  {d['mean']:>18.1f}  {d['cvar_0_7']:>8.1f}")
PY
