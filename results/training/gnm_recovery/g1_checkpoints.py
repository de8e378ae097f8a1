"""Gate G1 (RoboMaster, obstacle-free TE + CY, privileged localization) at chosen checkpoints of a run,
``trials`` per env, resumable (a checkpoint with a g1.json is kept).

    PYTHONPATH=. .venv/bin/python results/training/gnm_recovery/g1_checkpoints.py <run dir> <out dir> <trials> STEP...
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "scripts"))
from learning_curve import g1_goal_rate  # noqa: E402

run, out, trials = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
for step in sys.argv[4:]:
    target = out / f"g1_{int(step):06d}"
    if (target / "g1.json").is_file():
        continue
    result = g1_goal_rate(run / "checkpoints" / f"{int(step):06d}" / "pretrained_model", trials, target)
    (target / "g1.json").write_text(json.dumps({"step": int(step), **result}, indent=1))
    print(json.dumps({"step": int(step), **result}), flush=True)
