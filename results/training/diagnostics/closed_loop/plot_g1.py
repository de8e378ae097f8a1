import json, sys
import numpy as np, matplotlib
matplotlib.use("Agg"); import matplotlib.pyplot as plt
from lerobot_safernav.sim.world.layouts import make_layout
from lerobot_safernav.sim.evaluation.benchmark_report import draw_map
r = json.load(open(sys.argv[1])); out = sys.argv[2]
fig, axes = plt.subplots(1, 2, figsize=(13, 6))
for ax, env in zip(axes, ("TE", "CY")):
    lay = make_layout(env.lower(), obstacles=False)
    draw_map(ax, lay)
    for e in r["episodes"]:
        if e["env"] == env:
            t = np.array(e["trajectory"]); ax.plot(t[:, 0], t[:, 1], "-", lw=1.2); ax.plot(*t[-1, :2], "o", mec="k")
    ax.set_title(env); ax.set_aspect("equal")
fig.savefig(out, dpi=80, bbox_inches="tight")
