#!/usr/bin/env bash
# The SIGKILL campaign of issue #18 (docs/reliability.md): TRIALS debug pipelines with all five agents,
# each killed KILLS times (at random moments and while it writes files), rerun to the end, and
# compared file by file with an uninterrupted run. CI runs the same test with 1 trial of 3 kills.
#
#   scripts/kill9.sh [TRIALS] [KILLS] [SEED]     (default 20 trials x 3 kills, seed 0)
#
# About 30 s per trial on an idle 2-core machine, plus the build.
set -euo pipefail
cd "$(dirname "$0")/.."
export LODAC_KILL9_TRIALS="${1:-20}" LODAC_KILL9_KILLS="${2:-3}" LODAC_KILL9_SEED="${3:-0}"
exec cargo test --release --features mujoco --test it kill9:: -- --nocapture
