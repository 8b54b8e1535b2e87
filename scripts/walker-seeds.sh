#!/usr/bin/env bash
# How much of a walker_walk result is the agent's seed (issue #14: one seed of one model is not a
# ranking). Trains each of ALGOS with each agent seed of SEEDS on the dataset's world model (the one
# scripts/walker.sh trained, named by its pipeline record), two runs side by side on one thread each,
# and evaluates every run on the same 100 episodes (the pipeline's evaluation seed, EVAL_SEED), so the
# agents differ only in their training seed and their returns pair episode by episode. Seed 0 is the
# pipeline's own run. Prints mean and CVaR_0.7 per run and the mean and spread over seeds.
# Resumable: rerun the same command.
#
#   scripts/walker-seeds.sh                                       # LODAC, LODAC-neutral, seeds 1 2 on medium
#   DATASET=expert_replay SEEDS="1 2 3" scripts/walker-seeds.sh
#   ALGOS="lompo combo" scripts/walker-seeds.sh
#   NAME=cql-fixed-5 SETS="lodac.cql_lagrange=false lodac.cql_weight=5.0" SEEDS="1 2 3" scripts/walker-seeds.sh
#   BUDGET_MODEL=5000-b64 SEEDS="1" scripts/walker-seeds.sh     # on a model of scripts/walker-budget.sh
#
# With NAME and SETS, every run takes the `--set` values of SETS on top of the `cpu` preset, and seed 0
# is scripts/walker-ablations.sh's run of that name (runs/walker-logs/<dataset>-seed0-<algo>-<NAME>.json),
# so the same settings go with every seed.
#
# With BUDGET_MODEL, the agents train on scripts/walker-budget.sh's model runs/walker-budget/world-model-
# <dataset>-seed<EVAL_SEED>-<BUDGET_MODEL> (e.g. 5000-b64) instead of the pipeline's, and seed 0 is
# walker-budget.sh's agent on it (runs/walker-budget/<algo>[-<NAME>]-<dataset>-seed0-wm<BUDGET_MODEL>, its
# evaluation at the preset's length).
#
# Runs go to runs/walker-seeds/<algo>[-<NAME>][-wm<BUDGET_MODEL>]-<dataset>-seed<N>, logs to
# runs/walker-logs/seeds-*.log.
set -euo pipefail
cd "$(dirname "$0")/.."

LODAC=${LODAC:-target/release/lodac}
DATASET=${DATASET:-medium}
ALGOS=${ALGOS:-"lodac lodac-neutral"}
SEEDS=${SEEDS:-"1 2"}
EVAL_SEED=${EVAL_SEED:-0}
NAME=${NAME:-}
SETS=${SETS:-}
BUDGET_MODEL=${BUDGET_MODEL:-}
[[ -n "$NAME" && -z "$SETS" ]] && { echo "walker-seeds.sh: NAME=$NAME without SETS (name the settings it stands for)" >&2; exit 1; }
[[ -z "$NAME" && -n "$SETS" ]] && { echo "walker-seeds.sh: SETS without NAME (runs with other settings need their own name)" >&2; exit 1; }
sets=()
for kv in $SETS; do sets+=(--set "$kv"); done
record=runs/walker-logs/$DATASET-seed$EVAL_SEED.json
[[ -f "$record" ]] || { echo "walker-seeds.sh: no $record (run scripts/walker.sh for $DATASET first)" >&2; exit 1; }
stage_dir() {
  python3 -c 'import json,sys; print(next((s["dir"] for s in json.load(open(sys.argv[1]))["stages"] if s["stage"] == sys.argv[2]), ""))' "$record" "$1"
}
if [[ -n "$BUDGET_MODEL" ]]; then
  wm=runs/walker-budget/world-model-$DATASET-seed$EVAL_SEED-$BUDGET_MODEL
  [[ -f "$wm/probe/bc.json" ]] || { echo "walker-seeds.sh: no finished world model $wm (scripts/walker-budget.sh trains it and then probes it)" >&2; exit 1; }
  # The preset's agent length: seed 0's evaluation of that length is the one the other seeds pair with.
  agent_length=$("$LODAC" config show --preset cpu --set env.task=walker_walk |
    python3 -c 'import sys,tomllib; a=tomllib.load(sys.stdin.buffer)["agent"]; print(a["iterations"] * a["actor_critic_steps"])')
else
  wm=$(stage_dir world_model)
  [[ -f "$wm/done.json" ]] || { echo "walker-seeds.sh: $record names no finished world model" >&2; exit 1; }
  agent_length=
fi

# One run: train (or continue) ALGO with agent seed SEED, then its 100-episode evaluation.
train_and_evaluate() {
  local algo=$1 seed=$2
  local tag=$algo${NAME:+-$NAME}${BUDGET_MODEL:+-wm$BUDGET_MODEL}
  local run=runs/walker-seeds/$tag-$DATASET-seed$seed
  local log=runs/walker-logs/seeds-$tag-$DATASET-seed$seed.log
  [[ -f "$run/eval/report.json" ]] && return
  local resume=()
  [[ -f "$run/config.toml" ]] && resume=(--resume)
  RAYON_NUM_THREADS=1 "$LODAC" agent train --algo "$algo" --world-model "$wm" --preset cpu \
    --set run.seed="$seed" --set env.task=walker_walk "${sets[@]}" --run-dir "$run" "${resume[@]}" >> "$log" 2>&1
  RAYON_NUM_THREADS=1 "$LODAC" eval --run "$run" --episodes 100 --seed "$EVAL_SEED" --no-gif >> "$log" 2>&1
}

mkdir -p runs/walker-seeds runs/walker-logs
jobs=()
for seed in $SEEDS; do
  for algo in $ALGOS; do jobs+=("$algo $seed"); done
done
# Two at a time (the machine's two cores), each waited for: a failed run stops the script.
for ((i = 0; i < ${#jobs[@]}; i += 2)); do
  pids=()
  for job in "${jobs[@]:i:2}"; do
    echo "walker-seeds.sh: $job ($(date -u))"
    # shellcheck disable=SC2086
    train_and_evaluate $job &
    pids+=($!)
  done
  for pid in "${pids[@]}"; do wait "$pid"; done
done

python3 - "$record" "$DATASET" "$ALGOS" "$SEEDS" "$NAME" "$BUDGET_MODEL" "$agent_length" <<'PY'
import json, os, statistics, sys
record, dataset, algos, seeds, name = sys.argv[1], sys.argv[2], sys.argv[3].split(), sys.argv[4].split(), sys.argv[5]
budget_model, agent_length = sys.argv[6], sys.argv[7]
def stage_dirs(path):
    if not os.path.isfile(path):
        return {}
    return {s["stage"]: s["dir"] for s in json.load(open(path))["stages"]}
stages = stage_dirs(record)
def summary(run, eval_dir="eval"):
    path = f"{run}/{eval_dir}/report.json"
    if not os.path.isfile(path):
        return None
    return {x["reward"]: x["summary"] for x in json.load(open(path))["results"]}
if budget_model:
    where = f"scripts/walker-budget.sh's (model {budget_model})"
else:
    where = f"scripts/walker-ablations.sh's {name}" if name else "the pipeline's"
print(f"{dataset}: 100-episode evaluations (the same episodes) by agent seed; seed 0 is {where} run")
print(f"{'algo':<26} {'seed':>4}  {'stochastic mean':>15}  {'CVaR_0.7':>8}  {'deterministic mean':>18}  {'CVaR_0.7':>8}")
for algo in algos:
    base = f"{algo}-{name}" if name else algo
    tag = f"{base}-wm{budget_model}" if budget_model else base
    if budget_model:
        zero = (f"runs/walker-budget/{base}-{dataset}-seed0-wm{budget_model}", f"eval-{agent_length}")
    else:
        own = stage_dirs(record.replace(".json", f"-{tag}.json")) if name else stages
        zero = (own.get(f"agent:{algo}", ""), "eval")
    runs = [("0", zero)] + [(s, (f"runs/walker-seeds/{tag}-{dataset}-seed{s}", "eval")) for s in seeds]
    got = []
    for seed, (run, eval_dir) in runs:
        r = summary(run, eval_dir) if run else None
        if r is None:
            print(f"{tag:<26} {seed:>4}  {'not evaluated':>15}")
            continue
        s, d = r["stochastic"], r["deterministic"]
        got.append((s["mean"], s["cvar_0_7"]))
        print(f"{tag:<26} {seed:>4}  {s['mean']:>15.1f}  {s['cvar_0_7']:>8.1f}  {d['mean']:>18.1f}  {d['cvar_0_7']:>8.1f}")
    if len(got) > 1:
        m = [g[0] for g in got]; c = [g[1] for g in got]
        print(f"{tag:<26} {'all':>4}  {statistics.mean(m):>9.1f} ± {statistics.stdev(m):<4.1f}  {statistics.mean(c):>5.1f} ± {statistics.stdev(c):.1f}   (mean ± standard deviation over {len(got)} seeds)")
PY
