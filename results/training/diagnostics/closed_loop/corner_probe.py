"""Open loop at CY's first corner: label vs prediction of waypoint 2's lateral offset on the expert's own
frames (goal = the frame k ahead), by position along the first corridor."""
import sys, json, io, glob
import numpy as np, pandas as pd, torch
from PIL import Image
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
ckpt = sys.argv[1]
policy, pre, _ = load_policy(ckpt); policy.eval()
side = json.load(open('/work/tw20/tecy/sim_episodes.json'))["episodes"]
df = pd.concat([pd.read_parquet(f) for f in sorted(glob.glob('/work/tw20/tecy/data/*/*.parquet'))], ignore_index=True)
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1); STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
def img(i): return (torch.from_numpy(np.asarray(Image.open(io.BytesIO(df['observation.image'][i]['bytes'])).convert('RGB'))).permute(2,0,1).float()/255 - MEAN)/STD
rows = []
for e in side:
    if e["layout"] != sys.argv[2]: continue
    idx = np.where(df.episode_index.values == e["episode_index"])[0]
    P = np.stack(df.pose.values[idx]); A = np.stack(df.action.values[idx]).reshape(-1, 5, 4)
    for j in range(5, min(len(idx) - 9, 30)):
        ctx = torch.stack([img(idx[j - k]) for k in range(5, -1, -1)])[None]
        for k in (3, 5, 8):
            goal = img(idx[j + k])[None]
            with torch.no_grad():
                out = policy.model(ctx, goal)
            pred = out.action[0, 2, 1].item() * 0.2
            rows.append((e["episode_index"], j, P[j, 0], P[j, 1], k, A[j, 2, 1], pred))
rows = np.array(rows)
for x0 in np.arange(0, 5, 0.5):
    m = (rows[:, 2] >= x0) & (rows[:, 2] < x0 + 0.5) & (rows[:, 3] > -0.6)
    if m.any(): print(f"x {x0:.1f}-{x0+0.5:.1f}  n {m.sum():3d}  label wp2 y {rows[m,5].mean():+.3f}  pred {rows[m,6].mean():+.3f}")
