"""G1 as scripts/learning_curve.py runs it, but with topomap nodes every TOPOMAP_EVERY 4 Hz frames
(the full scale: 20, 1 m) so the subgoal image is nearer: tests whether the far subgoal pulls the policy
across the corner.

    PYTHONPATH=<checkout> HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python g1_nodes.py CKPT OUT TRIALS TOPOMAP_EVERY [policy]

With a fifth argument ``policy`` it is G2 instead: the policy localizes on the topomap by its own
distance head (ViNT's navigate.py rule) rather than by the privileged route position.
"""

import json
import sys
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig

from lerobot_safernav.policies.registry import policy_spec
from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
from lerobot_safernav.sim.evaluation.study import Study, goal_rate_summary
from lerobot_safernav.sim.evaluation.study_scales import SCALES

checkpoint, out, trials, every = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
localization = sys.argv[5] if len(sys.argv) > 5 else "privileged"
study = Study(SCALES["full"], out=out, work=out)
settings = study.benchmark_settings(
    robots=["robomaster"], obstacles=False, dynamic=[], trials=trials, localization=localization,
    plots=False, topomap_every=every,
)
role = policy_spec(PreTrainedConfig.from_pretrained(str(checkpoint)).type).roles[0]
report = run_benchmark({role.name: str(checkpoint)}, [role.methods[0].key], settings, out)
summary = {"topomap_every": every, "localization": localization, **goal_rate_summary(report)}
(out / ("g1.json" if localization == "privileged" else "g2.json")).write_text(json.dumps(summary, indent=1))
print(json.dumps(summary))
