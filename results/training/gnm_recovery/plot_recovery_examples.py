"""Recovery runs as generate_dataset(recovery_runs=...) draws them (the first 8 of turns400r), drawn over
their corridors: the veer (red) within the first 5 strided frames, then the expert's recovery (blue).

    PYTHONPATH=. .venv/bin/python results/training/gnm_recovery/plot_recovery_examples.py /work/tw21/turns400r
"""

import sys

import matplotlib.pyplot as plt
import numpy as np

from lerobot_safernav.sim.datagen import episode_layout, layout_seed, load_sidecar
from lerobot_safernav.sim.preview import draw_layout
from lerobot_safernav.sim.world.expert import Veer, run_expert

root = sys.argv[1]
entries = [e for e in load_sidecar(root)["episodes"] if "recovery" in e][:8]
fig, axes = plt.subplots(2, 4, figsize=(16, 8))
for ax, entry in zip(axes.flat, entries):
    layout = episode_layout(entry)
    rec = entry["recovery"]
    veer = Veer(**rec["veer"])
    rollout = run_expert(
        layout, "robomaster", rng=np.random.default_rng(0), render=False, steering_noise=0.0,
        start_pose=np.array(rec["start_pose"]), veer=veer, max_steps=20 + 120,
    )
    draw_layout(ax, layout)
    lead = veer.start_step + veer.num_steps
    ax.plot(*rollout.positions[: lead + 1].T, "r-", lw=2, label="veer (context only)")
    ax.plot(*rollout.positions[lead:].T, "b-", lw=1.5, label="expert recovery (labelled)")
    ax.plot(*rollout.positions[lead], "ko", ms=4)
    lo, hi = rollout.positions.min(0) - 1.5, rollout.positions.max(0) + 1.5
    ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_aspect("equal")
    ax.set_title(f"run {rec['run']}: {veer.num_steps} steps at {veer.angular_speed:+.2f} rad/s", fontsize=9)
axes.flat[0].legend(fontsize=8, loc="best")
fig.suptitle("Recovery episodes (without the OU steering noise of the stored runs)")
fig.tight_layout()
fig.savefig(sys.argv[2] if len(sys.argv) > 2 else "recovery_examples.png", dpi=80)
