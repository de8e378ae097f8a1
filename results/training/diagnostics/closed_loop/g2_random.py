"""G2 on held-out randomized obstacle-free corridors (8-16 m, seed 11): the policy's own topomap
localization, nodes every 6 frames, CLOSE_THRESHOLD.

    PYTHONPATH=<checkout> HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python g2_random.py CKPT OUT TRIALS CLOSE_THRESHOLD
"""
import json, sys
from pathlib import Path
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
from lerobot_safernav.sim.evaluation.study_scales import SCALES
ckpt, out, trials, close = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
study = Study(SCALES["full"], out=out, work=out)
s = study.benchmark_settings(robots=["robomaster"], envs=["random"], obstacles=False, dynamic=[], trials=trials,
    localization="policy", plots=False, topomap_every=6, close_threshold=close, goal_at_m=None,
    random_length_range=(8.0, 16.0), seed=11)
r = run_benchmark({"gnm": ckpt}, ["gnm"], s, out)
summary = {"env": "random (held out, seed 11)", "close_threshold": close, **goal_rate_summary(r)}
(out / "g2.json").write_text(json.dumps(summary, indent=1)); print(json.dumps(summary))
