#!/usr/bin/env bash
# The LODAC ablations of docs/walker.md (leads 3 and 4 on medium, the expert leads of session 19), each
# a `lodac pipeline` of one agent (LODAC, or LODAC-neutral for a name that starts with `neutral-`) in
# the dataset's world model of scripts/walker.sh (run that first, at least with
# `DATASETS=<dataset> UNTIL=world-model`), seed 0, `cpu` preset plus the settings below. Resumable and
# content-addressed like scripts/walker.sh: rerun after an interruption.
#
#   scripts/walker-ablations.sh                  # every medium ablation, one after the other
#   ABLATIONS="alpha-lr-3e-3 cql-fixed-1" scripts/walker-ablations.sh
#   PARALLEL=1 scripts/walker-ablations.sh       # all at once, one process and one rayon thread each
#   DATASET=expert ABLATIONS="real-0.75" scripts/walker-ablations.sh
#   PARALLEL=1 ABLATIONS="cql-fixed-5 neutral-cql-fixed-5" scripts/walker-ablations.sh   # medium, session 25
#   PARALLEL=1 ABLATIONS="penalty-5 neutral-penalty-5" scripts/walker-ablations.sh       # medium, session 26
#
# Logs and records: runs/walker-logs/<dataset>-seed0-<agent>-<ablation>.{log,json}.
set -euo pipefail
cd "$(dirname "$0")/.."

LODAC=${LODAC:-}
SEED=${SEED:-0}
PARALLEL=${PARALLEL:-}
DATASET=${DATASET:-medium}
LOGS=runs/walker-logs
data=data/walker_walk/$DATASET-stochastic
mkdir -p "$LOGS"
[[ -f "$data/manifest.json" ]] || { echo "no $data: run DATASETS=$DATASET scripts/walker.sh first" >&2; exit 1; }

if [[ -z "$LODAC" ]]; then
  cargo build --release --features mujoco
  LODAC=target/release/lodac
fi

# name -> the `--set` values on top of the `cpu` preset.
declare -A SETTINGS=(
  # Lead 3: CODAC's soft target `Z' - beta log pi` instead of the preset's plain one.
  [soft-backup]="lodac.backup=soft"
  # Lead 4: the CQL multiplier, ten times faster (CODAC's rate is 3e-4).
  [alpha-lr-3e-3]="lodac.cql_alpha_lr=0.003"
  # Lead 4: a fixed CQL weight 1 instead of the Lagrange form (the quick preset's setting).
  [cql-fixed-1]="lodac.cql_lagrange=false lodac.cql_weight=1.0"
  # Lead 4: LODAC-neutral beside alpha-lr-3e-3, for the paper's CVaR-against-mean comparison.
  [neutral-alpha-lr-3e-3]="lodac.cql_alpha_lr=0.003"
  # Expert (session 19): CODAC's multiplier rate, so that the CQL term, which pushes Q up at the data's
  # actions, stays on for thousands of updates instead of switching off by 2000.
  [alpha-lr-3e-4]="lodac.cql_alpha_lr=0.0003"
  # Expert (session 19): a fixed CQL weight 5 (COMBO's range is 0.5-5), a push-down on the values of
  # the states the model invents that never switches off.
  [cql-fixed-5]="lodac.cql_lagrange=false lodac.cql_weight=5.0"
  # Expert (session 19): three quarters of each batch from B_latent (real rewards), a quarter from the
  # model's rollouts, whose reward head is optimistic off the expert's states.
  [real-0.75]="lodac.batch_real=192 lodac.batch_synthetic=64"
  # Expert (session 19): almost no model rollouts in the batches (255 B_latent rows with real rewards
  # and 1 synthetic row; the key's range starts at 1): whether the model's optimistic rewards are what
  # keeps LODAC down on expert.
  [real-255]="lodac.batch_real=255 lodac.batch_synthetic=1"
  # Expert (session 20): TD3+BC's imitation term on the B_latent rows, at TD3+BC's alpha 2.5 and at a
  # weaker imitation (alpha 10): not in the paper, V-D4RL's finding that imitation is what works on
  # narrow expert data (lodac.bc_alpha in docs/algorithms/lodac.md).
  [bc-2.5]="lodac.bc_alpha=2.5"
  [bc-10]="lodac.bc_alpha=10.0"
  [neutral-bc-2.5]="lodac.bc_alpha=2.5"
  # Medium, Zen 5 series (session 25): the Lagrange rule switched the CQL penalty off within 5000
  # updates (the gap stays below the threshold of 10) and LODAC went where the model's reward is
  # wrong (correlation 0.27 five imagined steps on): a fixed weight 5 keeps it on, with its neutral
  # twin for the CVaR-against-mean comparison. Result: both lower (122.8 / 54.9, 139.2 / 60.6), the
  # critic's values part without bound (docs/walker.md).
  [neutral-cql-fixed-5]="lodac.cql_lagrange=false lodac.cql_weight=5.0"
  # Medium, Zen 5 series (session 26): LOMPO's uncertainty penalty on the synthetic rewards
  # (r - 5 std_k log p_k, LOMPO's lambda), not in the paper as written: along LODAC's episodes the
  # model's reward is wrong where LOMPO's, trained on penalised rewards in the same model, is right
  # (agent-reward correlation 0.27 against 0.65 five steps on), and a fixed CQL weight drove the
  # critic's values apart instead (gap -1265 and quantile spread 1492 at 20K updates). Result: inside
  # the agent seed's spread (LODAC 150.3 / 79.5, LODAC-neutral 178.0 / 100.2; docs/walker.md).
  [penalty-5]="lodac.penalty_lambda=5.0"
  [neutral-penalty-5]="lodac.penalty_lambda=5.0"
)
ABLATIONS=${ABLATIONS:-"soft-backup alpha-lr-3e-3 cql-fixed-1 neutral-alpha-lr-3e-3"}

run() {
  local name=$1 sets=() algo=lodac
  [[ "$name" == neutral-* ]] && algo=lodac-neutral
  for kv in ${SETTINGS[$name]:?unknown ablation $name}; do sets+=(--set "$kv"); done
  local env=()
  [[ -n "$PARALLEL" ]] && env=(RAYON_NUM_THREADS=1)
  env "${env[@]}" "$LODAC" pipeline --task walker_walk --dataset-dir "$data" --algo "$algo" \
    --preset cpu --set run.seed="$SEED" "${sets[@]}" \
    --record "$LOGS/$DATASET-seed$SEED-$algo-${name#neutral-}.json" >> "$LOGS/$DATASET-seed$SEED-$algo-${name#neutral-}.log" 2>&1
}

for name in $ABLATIONS; do
  if [[ -n "$PARALLEL" ]]; then run "$name" & else run "$name"; fi
done
wait
