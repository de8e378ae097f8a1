"""G1 with a static context (every context frame = the live one): does the closed-loop early turn come
from the context's motion?"""
import sys, json
from pathlib import Path
from lerobot_safernav.policies import policy_common
policy_common.ContextHistory.context = lambda self: [self.entries[-1]] * (len(self.entries) // self.every + 1 if self.every else 1)
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
from lerobot_safernav.sim.evaluation.study_scales import SCALES
ckpt, out = sys.argv[1], Path(sys.argv[2])
study = Study(SCALES["full"], out=out, work=out)
s = study.benchmark_settings(robots=["robomaster"], obstacles=False, dynamic=[], trials=5, localization="privileged", plots=False)
r = goal_rate_summary(run_benchmark({"gnm": ckpt}, ["gnm"], s, out)); print(json.dumps(r))
