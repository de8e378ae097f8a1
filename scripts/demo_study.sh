#!/usr/bin/env bash
# `make demo-study`, on 2 CPU cores: the simulator study at toy scale
# (`safernav-sim study --scale demo`): simulated data (with recovery runs) -> lerobot-train gnm -> lerobot-train safernav on it
# and its two ablations from it -> gates -> closed-loop benchmark -> tables. A pipeline check: its
# numbers are not results (those are `make study`'s, committed under results/sim_study/).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=outputs/demo_study
rm -rf "$OUT"
export HF_HUB_OFFLINE=1
start=$(date +%s)
.venv/bin/safernav-sim study --scale demo --out "$OUT/results" --work "$OUT/work"
echo
cat "$OUT/results/tables.md"
echo
echo "demo-study finished in $(( $(date +%s) - start )) s: a pipeline check at toy scale ($OUT/results/tables.md);"
echo "the full result is results/sim_study/tables.md (make study)."
