import sys, json
from pathlib import Path
sys.path.insert(0, "/work/wt-eval/scripts")
from learning_curve import g1_goal_rate
ckpt = Path(sys.argv[1]); out = Path(sys.argv[2])
r = g1_goal_rate(ckpt, int(sys.argv[3]) if len(sys.argv) > 3 else 5, out)
print(json.dumps(r)); (out / "g1.json").write_text(json.dumps(r, indent=1))
