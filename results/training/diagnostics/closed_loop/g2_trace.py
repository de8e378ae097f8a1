"""One CY G2 trial (nodes every 6 frames, ViNT's radius 4 and close threshold 3): per decision, the
true route node, the policy's localization and its predicted distances over the candidate window.

    PYTHONPATH=<checkout> HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python g2_trace.py CKPT OUT
"""
import json, sys
from pathlib import Path
import numpy as np
from lerobot_safernav.sim.evaluation import adapters as A
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study
from lerobot_safernav.sim.evaluation.study_scales import SCALES
ckpt, out = sys.argv[1], Path(sys.argv[2])
rows = []
orig = A.PolicyAdapter.decision_from
def traced(self, cmd, obs):
    arcs = self.task.recorded.node_arcs
    true_node = int(np.argmin(np.abs(arcs - self.task.route_arc())))
    rows.append({"t": float(obs.time), "arc": float(self.task.route_arc()), "true_node": true_node,
                 "closest": int(cmd.closest_node), "distances": [round(float(d), 2) for d in (cmd.distances if cmd.distances is not None else [])]})
    return orig(self, cmd, obs)
A.PolicyAdapter.decision_from = traced
study = Study(SCALES["full"], out=out, work=out)
s = study.benchmark_settings(robots=["robomaster"], envs=["cy"], obstacles=False, dynamic=[], trials=1,
    localization="policy", plots=True, topomap_every=6)
run_benchmark({"gnm": ckpt}, ["gnm"], s, out)
(out / "trace.json").write_text(json.dumps(rows))
for r in rows[::4]:
    print(r["t"], round(r["arc"], 2), r["true_node"], r["closest"], r["distances"])
