#!/usr/bin/env bash
# `make demo`, on 2 CPU cores: the committed GNM backbone driving the obstacle-free TE and CY, a short
# SAFER-Nav fine-tune from it, and the two side by side on a few box corridors (`safernav-sim demo`).
# It writes outputs/demo/report/report.md with the trajectory pictures and an MP4 of one run, and
# prints where they are. The toy-scale study is `make demo-study`.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1
.venv/bin/safernav-sim demo --out outputs/demo/report --work outputs/demo/work "$@"
