#!/usr/bin/env bash
# Refactors must not change a number (issue #17): with the same seed, two lodac binaries (before and
# after a change) train a debug world model and each of the five agents on the same small dataset,
# and every logged value (timings left out) is compared. Then each binary evaluates the agents the
# *old* binary trained (3 episodes from the same seed): the reports must agree, so checkpoints written
# before the change still load. Last, both binaries make every kind of dataset (random, scripted, mixed,
# and expert / medium / expert_replay from one small SAC run): the episode files must be byte-identical
# and the manifests equal. With BITCHECK_WALKER=1 (a `--features mujoco` build), both binaries also run
# a whole walker_walk `debug` pipeline with the five agents: every metrics.jsonl value, returns.csv and
# evaluation report must agree. With BITCHECK_QUICKSTART=1, both binaries also run `lodac quickstart`
# (about 8 minutes each on 2 cores, side by side): the same files and its printed results table.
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
"$OLD" behaviour train --task point_mass_risky --steps 600 --preset debug --set sac.eval_every=200 \
  --run-dir $T/sac -q
for b in old new; do
  L=$OLD; [[ $b == new ]] && L=$NEW
  for p in random scripted mixed; do
    "$L" dataset make --task point_mass_risky --policy $p --transitions 300 --reference-episodes 2 \
      --stochastic --out $T/ds-$p-$b -q > /dev/null
  done
  for k in expert medium expert_replay; do
    "$L" dataset make --kind $k --from $T/sac --transitions 300 --reference-episodes 2 --stochastic \
      --out $T/ds-$k-$b -q > /dev/null
  done
done
if [[ ${BITCHECK_WALKER:-0} == 1 ]]; then
  for b in old new; do
    L=$OLD; [[ $b == new ]] && L=$NEW
    "$L" pipeline --task walker_walk --preset debug --algo lodac,lodac-neutral,lompo,combo,lodac-o \
      --set run.runs_dir=$T/walker-$b -q > $T/walker-$b.txt
  done
fi
if [[ ${BITCHECK_QUICKSTART:-0} == 1 ]]; then
  # The quickstart itself (point_mass_risky, `quick` preset, five agents, 100-episode evaluations),
  # the two binaries side by side.
  "$OLD" quickstart --set run.runs_dir=$T/quickstart-old -q > $T/quickstart-old.txt &
  "$NEW" quickstart --set run.runs_dir=$T/quickstart-new -q > $T/quickstart-new.txt &
  wait
fi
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
import hashlib, os
def files(d):
    out = {}
    for n in sorted(os.listdir(d)):
        if n.endswith(".npz"):
            out[n] = hashlib.sha256(open(os.path.join(d, n), "rb").read()).hexdigest()
    return out
for k in ["random", "scripted", "mixed", "expert", "medium", "expert_replay"]:
    a, b = f"{T}/ds-{k}-old", f"{T}/ds-{k}-new"
    same = files(a) == files(b) and json.load(open(f"{a}/manifest.json")) == json.load(open(f"{b}/manifest.json"))
    print(f"dataset {k}: {len(files(a))} episode files, {'byte-identical, same manifest' if same else 'DIFFERENT'}")
    differ += not same
def tree(root):
    out = {}
    for dirpath, _, names in os.walk(root):
        for n in names:
            p = os.path.join(dirpath, n); rel = os.path.relpath(p, root)
            if n == "metrics.jsonl":
                out[rel] = load(p)
            elif n == "returns.csv":
                out[rel] = open(p).read()
            elif n == "report.json" and "/eval" in rel:
                out[rel] = json.load(open(p))["results"]
    return out
def results_table(path, runs_dir):
    # The printed results: the lines from "results" on (the stage times above them are timings),
    # with the binary's own runs folder in the paths named and the total wall time left out.
    lines = open(path).read().replace(runs_dir, "RUNS").splitlines()
    start = next((i for i, l in enumerate(lines) if l.startswith("results")), len(lines))
    return [l for l in lines[start:] if " finished in " not in l]
for name, label in [("walker", "walker debug pipeline"), ("quickstart", "quickstart")]:
    if not os.path.isdir(f"{T}/{name}-old/pipeline"):
        continue
    a, b = tree(f"{T}/{name}-old/pipeline"), tree(f"{T}/{name}-new/pipeline")
    ta = results_table(f"{T}/{name}-old.txt", f"{T}/{name}-old")
    tb = results_table(f"{T}/{name}-new.txt", f"{T}/{name}-new")
    same = a == b and len(a) > 0 and ta == tb and len(ta) > 0
    print(f"{label}: {len(a)} files and the {len(ta)}-line results table compared, {'bit-identical' if same else 'DIFFERENT'}")
    differ += not same
sys.exit(1 if differ else 0)
PY
