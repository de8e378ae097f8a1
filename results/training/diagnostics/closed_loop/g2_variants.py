"""G2 variants on one checkpoint: obstacle-free TE/CY (ENVS, e.g. "te,cy" or "cy"), topomap nodes every
EVERY 4 Hz frames, the policy's own topomap localization with RADIUS and CLOSE_THRESHOLD.

    PYTHONPATH=<checkout> HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python g2_variants.py CKPT OUT TRIALS EVERY RADIUS CLOSE_THRESHOLD ENVS
"""
import json, sys
from pathlib import Path
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
from lerobot_safernav.sim.evaluation.study_scales import SCALES
ckpt, out, trials, every, radius, close, envs = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), float(sys.argv[6]), sys.argv[7].split(",")
study = Study(SCALES["full"], out=out, work=out)
s = study.benchmark_settings(robots=["robomaster"], envs=envs, obstacles=False, dynamic=[], trials=trials,
    localization="policy", plots=True, topomap_every=every, radius=radius, close_threshold=close)
r = run_benchmark({"gnm": ckpt}, ["gnm"], s, out)
summary = {"topomap_every": every, "radius": radius, "close_threshold": close, **goal_rate_summary(r)}
(out / "g2.json").write_text(json.dumps(summary, indent=1)); print(json.dumps(summary))
