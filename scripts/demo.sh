#!/usr/bin/env bash
# The README's main job on the embedded default, on 2 CPU cores: the simulator study at toy scale
# (`safernav-sim study --scale demo`): simulated data (with recovery runs) -> lerobot-train gnm -> lerobot-train safernav on it
# and its two ablations from it -> gates -> closed-loop benchmark -> tables. A pipeline check: its
# numbers are not results (those are `make study`'s, committed under results/sim_study/).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=outputs/demo
rm -rf "$OUT"
export HF_HUB_OFFLINE=1
start=$(date +%s)
.venv/bin/safernav-sim study --scale demo --out "$OUT/results" --work "$OUT/work"
echo
cat "$OUT/results/tables.md" | head -40
echo
echo "demo finished in $(( $(date +%s) - start )) s: a pipeline check at toy scale ($OUT/results/tables.md);"
echo "the full result is results/sim_study/tables.md (make study)."
