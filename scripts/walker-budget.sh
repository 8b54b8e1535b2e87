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
#
# A summary table (updates, stochastic and deterministic mean / CVaR_0.7) is printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

LODAC=${LODAC:-target/release/lodac}
ALGO=${ALGO:-lodac}
DATASET=${DATASET:-medium}
SEED=${SEED:-0}
UPDATES=${UPDATES:-"40000 60000"}
record=runs/walker-logs/$DATASET-seed$SEED.json
[[ -f "$record" ]] || { echo "walker-budget.sh: no $record (run scripts/walker.sh for $DATASET first)" >&2; exit 1; }
stage_dir() {
  python3 -c 'import json,sys; print(next(s["dir"] for s in json.load(open(sys.argv[1]))["stages"] if s["stage"] == sys.argv[2]))' "$record" "$1"
}
wm=$(stage_dir world_model)
source_run=$(stage_dir "agent:$ALGO")
[[ -f "$source_run/eval/report.json" ]] || { echo "walker-budget.sh: $source_run is not evaluated yet" >&2; exit 1; }
run=runs/walker-budget/$ALGO-$DATASET-seed$SEED
steps_per_iteration=$(python3 -c 'import sys,tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["agent"]["actor_critic_steps"])' "$source_run/config.toml")
base_iterations=$(python3 -c 'import sys,tomllib; print(tomllib.load(open(sys.argv[1], "rb"))["agent"]["iterations"])' "$source_run/config.toml")
if [[ ! -d "$run" ]]; then
  mkdir -p runs/walker-budget
  rm -rf "$run.tmp"  # a copy a kill interrupted
  cp -r "$source_run" "$run.tmp"
  mv "$run.tmp/eval" "$run.tmp/eval-$((base_iterations * steps_per_iteration))"
  mv "$run.tmp" "$run"
fi
log=runs/walker-logs/budget-$ALGO-$DATASET-seed$SEED.log
for total in $UPDATES; do
  (( total % steps_per_iteration == 0 )) || { echo "walker-budget.sh: $total is not a multiple of $steps_per_iteration" >&2; exit 1; }
  [[ -f "$run/eval-$total/report.json" ]] && continue
  # The algorithm's `[section]` name: lodac-neutral and lodac share `[lodac]`; only its length changes.
  "$LODAC" agent train --algo "$ALGO" --world-model "$wm" --preset cpu --set run.seed="$SEED" \
    --set env.task=walker_walk --set agent.iterations=$((total / steps_per_iteration)) \
    --run-dir "$run" --resume 2>&1 | tee -a "$log"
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
