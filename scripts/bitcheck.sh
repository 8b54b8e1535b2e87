#!/usr/bin/env bash
# Refactors must not change a number (issue #17): with the same seed, two lodac binaries (before and
# after a change) train a debug world model and each of the five agents on the same small dataset,
# and every logged value (timings left out) is compared. Then each binary evaluates the agents the
# *old* binary trained (3 episodes from the same seed): the reports must agree, so checkpoints written
# before the change still load.
#
#   scripts/bitcheck.sh OLD_BINARY NEW_BINARY [WORK_DIR]
set -e
OLD=$1; NEW=$2; T=${3:-runs/bitcheck}; rm -rf "$T"; mkdir -p "$T"
"$OLD" dataset make --task point_mass_risky --policy random --transitions 400 --reference-episodes 2 --stochastic --out $T/data -q
for b in old new; do
  L=$OLD; [[ $b == new ]] && L=$NEW
  "$L" world-model train --dataset "$T/data" --preset debug --run-dir $T/wm-$b -q
  for a in lodac lodac-neutral lompo combo lodac-o; do
    "$L" agent train --algo $a --world-model $T/wm-$b --preset debug --run-dir $T/$a-$b -q
  done
done
for a in lodac lodac-neutral lompo combo lodac-o; do
  cp -r "$T/$a-old" "$T/$a-old-eval-new"
  "$OLD" eval --run "$T/$a-old" --episodes 3 --no-gif -q > /dev/null
  "$NEW" eval --run "$T/$a-old-eval-new" --episodes 3 --no-gif -q > /dev/null
done
python3 - "$T" <<'PY'
import json, sys
T = sys.argv[1]
def load(path):
    out = []
    for line in open(path):
        r = json.loads(line)
        tag = r.get("tag", "")
        if any(k in tag for k in ("per_sec", "sps", "secs", "time")):
            continue
        r.pop("wall_time", None)
        out.append(r)
    return out
differ = 0
for d in ["wm", "lodac", "lodac-neutral", "lompo", "combo", "lodac-o"]:
    a, b = load(f"{T}/{d}-old/metrics.jsonl"), load(f"{T}/{d}-new/metrics.jsonl")
    print(f"{d}: {len(a)} values, {'bit-identical' if a == b else 'DIFFERENT'}")
    differ += a != b
for d in ["lodac", "lodac-neutral", "lompo", "combo", "lodac-o"]:
    a = json.load(open(f"{T}/{d}-old/eval/report.json"))["results"]
    b = json.load(open(f"{T}/{d}-old-eval-new/eval/report.json"))["results"]
    print(f"{d}: the old binary's checkpoint, evaluated by both: {'the same' if a == b else 'DIFFERENT'}")
    differ += a != b
sys.exit(1 if differ else 0)
PY
