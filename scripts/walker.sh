#!/usr/bin/env bash
# Reproduce the walker_walk results of docs/walker.md from scratch, or continue them: the SAC behaviour
# policy, the paper's three datasets with App. B's stochastic reward, one world model per dataset (shared
# by every agent, as in the paper), the probes of each world model, the agents and their 100-episode
# evaluations from pixels, at the `cpu` preset, seed 0.
#
# Every stage is resumable and content-addressed (`lodac pipeline`): after an interruption, run the same
# command again and it continues where it stopped; finished stages are reused. Same seed, same binary,
# same machine: same numbers.
#
#   scripts/walker.sh                         # everything (days of a 2-core machine; see docs/walker.md)
#   DATASETS=medium scripts/walker.sh         # one dataset
#   UNTIL=world-model scripts/walker.sh       # stop after the world models and their probes
#   ALGOS=lodac,lodac-neutral scripts/walker.sh
#   SEED=1 scripts/walker.sh                  # another seed (its own datasets, models and agents)
#
# Logs go to runs/walker-logs/, each stage's table and reports to runs/walker-logs/<dataset>-seed<N>.json.
set -euo pipefail
cd "$(dirname "$0")/.."

LODAC=${LODAC:-}
DATASETS=${DATASETS:-"medium expert_replay expert"}
ALGOS=${ALGOS:-lodac,lodac-neutral,lompo,combo,lodac-o}
SEED=${SEED:-0}
UNTIL=${UNTIL:-}
SAC_RUN=${SAC_RUN:-runs/sac-walker-paper}
LOGS=runs/walker-logs
mkdir -p "$LOGS"

if [[ -z "$LODAC" ]]; then
  cargo build --release --features mujoco
  LODAC=target/release/lodac
fi
echo "walker.sh: $("$LODAC" --version) ($(git rev-parse --short HEAD 2>/dev/null || echo no-git))"

# 1. The behaviour policy: SAC on states, 250K agent steps (500K environment steps), the paper preset's
#    SAC (it is the same in `cpu`). About 1.5 h on 2 cores. `--resume` continues an interrupted run.
if [[ -f "$SAC_RUN/config.toml" ]]; then resume=(--resume); else resume=(); fi
"$LODAC" behaviour train --task walker_walk --steps 250000 --preset paper --run-dir "$SAC_RUN" \
  "${resume[@]}" 2>&1 | tee -a "$LOGS/behaviour.log"

for dataset in $DATASETS; do
  # 2. The dataset: 100K transitions from the SAC run (sampled behaviour actions), App. B's stochastic
  #    reward. The world model and agents below are addressed by its episode bytes (`--dataset-dir`).
  data="data/walker_walk/$dataset-stochastic"
  [[ "$SEED" == 0 ]] || data="$data-seed$SEED"
  if [[ ! -f "$data/manifest.json" ]]; then
    "$LODAC" dataset make --task walker_walk --kind "$dataset" --from "$SAC_RUN" --transitions 100000 \
      --stochastic --set run.seed="$SEED" --out "$data" 2>&1 | tee -a "$LOGS/$dataset-seed$SEED.log"
  fi
  record="$LOGS/$dataset-seed$SEED.json"
  pipeline=("$LODAC" pipeline --task walker_walk --dataset-dir "$data" --algo "$ALGOS" --preset cpu
    --set run.seed="$SEED" --record "$record")
  # 3. Its world model (one per dataset, shared by every agent), then the probes of that model
  #    (docs/walker.md, "The probes").
  "${pipeline[@]}" --until world-model 2>&1 | tee -a "$LOGS/$dataset-seed$SEED.log"
  wm=$(python3 -c 'import json,sys; print(next(s["dir"] for s in json.load(open(sys.argv[1]))["stages"] if s["stage"] == "world_model"))' "$record")
  for probe in actions position bc; do
    [[ -f "$wm/probe/$probe.json" ]] || "$LODAC" probe "$probe" --world-model "$wm" 2>&1 | tee -a "$LOGS/$dataset-seed$SEED.log"
  done
  [[ -n "$UNTIL" ]] && continue
  # 4-5. The agents (two at a time, `pipeline.parallel_agents`), their 100-episode evaluations, and the
  #      model's reward along each agent's own episodes.
  "${pipeline[@]}" 2>&1 | tee -a "$LOGS/$dataset-seed$SEED.log"
  for agent in $(python3 -c 'import json,sys; print(" ".join(s["dir"] for s in json.load(open(sys.argv[1]))["stages"] if s["stage"].startswith("agent:")))' "$record"); do
    [[ -f "$agent/probe/agent_reward.json" ]] || "$LODAC" probe agent-reward --run "$agent" 2>&1 | tee -a "$LOGS/$dataset-seed$SEED.log"
  done
done
