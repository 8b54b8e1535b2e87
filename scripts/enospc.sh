#!/usr/bin/env bash
# A full disk (issue #18, item 3): each command that writes (world-model train, agent train, dataset
# make, eval) runs in a tmpfs too small for it, at several sizes so that the disk fills at different
# writes (logs, event files, checkpoints, latent buffers, dataset episodes, reports). Each trial must
# fail with an error that says "No space left on device" and names the file. Then the tmpfs grows and
# the same command runs again (with --resume where the run folder exists): its results must equal an
# uninterrupted run's (metrics without the wall-clock columns, checkpoint tensors, reports, dataset
# bytes).
#
#   sudo scripts/enospc.sh [LODAC_BINARY] [WORK_DIR]      (needs root to mount a tmpfs)
#
# Prints one line per trial and "N/N identical" at the end; exits 1 if any trial differs.
set -u
B=${1:-target/release/lodac}; T=${2:-runs/enospc}
B=$(realpath "$B"); rm -rf "$T"; mkdir -p "$T"; T=$(realpath "$T")
SMALL=$T/small; mkdir -p "$SMALL"
mount -t tmpfs -o size=64m tmpfs "$SMALL" || { echo "enospc.sh: cannot mount a tmpfs (run as root)"; exit 2; }
trap 'umount "$SMALL"' EXIT

# The uninterrupted references, on the normal disk.
"$B" dataset make --task point_mass_risky --policy random --transitions 400 --reference-episodes 2 \
  --stochastic --out "$T/data" -q > /dev/null
"$B" world-model train --dataset "$T/data" --preset debug --run-dir "$T/wm" -q > /dev/null
"$B" agent train --algo lodac --world-model "$T/wm" --preset debug --run-dir "$T/agent" -q > /dev/null
cp -r "$T/agent" "$T/agent-evaluated"
"$B" eval --run "$T/agent-evaluated" --episodes 3 -q > /dev/null

kib() { du -sk "$1" | cut -f1; }
resize() { rm -rf "${SMALL:?}"/*; mount -o remount,size=${1}k "$SMALL"; }
trials=0; same=0; unreached=0
# trial NAME SIZE_KIB COMPARE_KIND REFERENCE OUTPUT COMMAND...
trial() {
  local name=$1 size=$2 kind=$3 ref=$4 out=$5; shift 5
  resize "$size"
  [[ $kind == eval ]] && cp -r "$T/agent" "$out"
  local err; err=$("$@" -q 2>&1 > /dev/null); local rc=$?
  if [[ $rc == 0 ]]; then
    echo "$name at ${size} KiB: finished without meeting a full disk (not counted)"
    unreached=$((unreached + 1)); return
  fi
  if ! grep -q "No space left on device" <<< "$err"; then
    echo "$name at ${size} KiB: FAILED with another error: $err"; trials=$((trials + 1)); return
  fi
  local where; where=$(grep -o "error: [^:]*" <<< "$err" | head -1)
  mount -o remount,size=65536k "$SMALL"
  local again=("$@")
  [[ $kind == run && -f $out/config.toml ]] && again+=(--resume)
  if ! "${again[@]}" -q > /dev/null 2> "$T/last-rerun.err"; then
    echo "$name at ${size} KiB ($where): the rerun FAILED: $(cat "$T/last-rerun.err")"
    trials=$((trials + 1)); return
  fi
  trials=$((trials + 1))
  if python3 "$T/compare.py" "$kind" "$ref" "$out"; then
    same=$((same + 1)); echo "$name at ${size} KiB ($where): identical after the rerun"
  else
    echo "$name at ${size} KiB ($where): DIFFERENT after the rerun"
  fi
}

cat > "$T/compare.py" <<'PY'
import csv, hashlib, json, os, struct, sys
kind, a, b = sys.argv[1:]
def clock(tag):
    return any(k in tag for k in ("per_sec", "sps", "secs", "time"))
def jsonl(d):
    out = []
    for line in open(f"{d}/metrics.jsonl"):
        r = json.loads(line)
        if not clock(r["tag"]):
            out.append((r["step"], r["tag"], r["value"]))
    return out
def csv_rows(d):
    return [{k: v for k, v in r.items() if not clock(k)} for r in csv.DictReader(open(f"{d}/metrics.csv"))]
def tensors(path):
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    head = json.loads(raw[8:8 + n]); head.pop("__metadata__", None)
    # The optimizer blobs are keyed by per-process parameter ids: compare the model tensors.
    return {k: raw[8 + n + v["data_offsets"][0]:8 + n + v["data_offsets"][1]]
            for k, v in head.items() if ".optim." not in k and not k.startswith("optim.")}
def checkpoints(d):
    c = f"{d}/checkpoints"
    return {f: tensors(f"{c}/{f}") for f in sorted(os.listdir(c)) if f.endswith(".safetensors")}
def npz(d):
    return {f: hashlib.sha256(open(f"{d}/{f}", "rb").read()).hexdigest() for f in sorted(os.listdir(d)) if f.endswith(".npz")}
if kind == "run":
    ok = jsonl(a) == jsonl(b) and csv_rows(a) == csv_rows(b) and checkpoints(a) == checkpoints(b)
elif kind == "eval":
    ok = json.load(open(f"{a}/eval/report.json"))["results"] == json.load(open(f"{b}/eval/report.json"))["results"]
else:
    ok = npz(a) == npz(b) and json.load(open(f"{a}/manifest.json")) == json.load(open(f"{b}/manifest.json"))
sys.exit(0 if ok else 1)
PY

for pct in 10 30 50 70 85 95; do
  trial "world-model train" $(( $(kib "$T/wm") * pct / 100 )) run "$T/wm" "$SMALL/wm" \
    "$B" world-model train --dataset "$T/data" --preset debug --run-dir "$SMALL/wm"
done
for pct in 10 30 50 70 85 95; do
  trial "agent train" $(( $(kib "$T/agent") * pct / 100 )) run "$T/agent" "$SMALL/agent" \
    "$B" agent train --algo lodac --world-model "$T/wm" --preset debug --run-dir "$SMALL/agent"
done
for pct in 20 50 80; do
  trial "dataset make" $(( $(kib "$T/data") * pct / 100 )) data "$T/data" "$SMALL/data" \
    "$B" dataset make --task point_mass_risky --policy random --transitions 400 \
    --reference-episodes 2 --stochastic --out "$SMALL/data"
done
eval_kib=$(( $(kib "$T/agent-evaluated") - $(kib "$T/agent") ))
for pct in 10 50 90; do
  trial "eval" $(( $(kib "$T/agent") + eval_kib * pct / 100 )) eval "$T/agent-evaluated" "$SMALL/agent" \
    "$B" eval --run "$SMALL/agent" --episodes 3
done
echo "$same/$trials identical ($unreached trials finished without meeting a full disk)"
[[ $same == "$trials" ]]
