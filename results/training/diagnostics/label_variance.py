"""Where the lateral label's variance sits: per dataset, the std of the 5th waypoint's y (action
column 17, metres), the fraction of frames with |y| > 0.2 m and their share of the variance, and the
turns per corridor (sim_episodes.json).

    .venv/bin/python results/training/diagnostics/label_variance.py ROOT [ROOT ...]
"""

import glob
import json
import sys

import numpy as np
import pandas as pd

print("| dataset | episodes | frames | lateral@5 std (m) | frames with abs(y) > 0.2 m | their share of the variance | turns per corridor | metres per turn |")
print("|---|---:|---:|---:|---:|---:|---:|---:|")
for root in sys.argv[1:]:
    frame = pd.concat(pd.read_parquet(f) for f in sorted(glob.glob(f"{root}/data/*/*.parquet")))
    y = np.stack(frame["action"].values)[:, 17]
    square = (y - y.mean()) ** 2
    turning = np.abs(y) > 0.2
    episodes = json.load(open(f"{root}/sim_episodes.json"))["episodes"]
    turns = np.array([e["num_turns"] for e in episodes])
    length = sum(e["route_length"] for e in episodes)
    print(
        f"| `{root.rstrip('/').split('/')[-1]}` | {len(episodes)} | {len(y)} | {y.std():.3f} | {turning.mean():.1%} | "
        f"{square[turning].sum() / square.sum():.1%} | {turns.mean():.2f} | {length / turns.sum():.1f} |"
    )
