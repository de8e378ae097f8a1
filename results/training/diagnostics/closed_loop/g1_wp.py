import sys, json
from pathlib import Path
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
from lerobot_safernav.sim.evaluation.study_scales import SCALES
ckpt, out, wp = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
study = Study(SCALES["full"], out=out, work=out)
s = study.benchmark_settings(robots=["robomaster"], obstacles=False, dynamic=[], trials=5, localization="privileged", plots=False, waypoint_index=wp)
r = goal_rate_summary(run_benchmark({"gnm": ckpt}, ["gnm"], s, out)); print(wp, json.dumps(r))
