"""Learnability check of the waypoint labels through the package's own training inputs: tiny
early-fusion CNNs trained in-process on the same LeRobot windows, pairs and labels as vint."""
import sys, time, json, os
from pathlib import Path
import torch
from torch import nn
from torch.nn import functional as F
sys.path.insert(0, "/work/wt-train20/scripts")
from learning_curve import heldout_windows
import lerobot_safernav  # noqa
from lerobot_safernav.check_checkpoint import load_policy
from lerobot_safernav.policy_common import training_inputs
from lerobot_safernav.vint_backbone import waypoints_from_head
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

torch.set_num_threads(int(os.environ.get("THREADS", "1")))
CKPT = "/work/tw20/vint_mnv3/checkpoints/000200/pretrained_model"
policy, pre, _ = load_policy(CKPT)
cfg = policy.config
root = Path("/work/tw20/free600")
meta = LeRobotDatasetMetadata("local/free600", root=root)
ds = LeRobotDataset("local/free600", root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=True, num_workers=1, drop_last=True,
                                     generator=torch.Generator().manual_seed(0))

def conv_net(cin):
    return nn.Sequential(
        nn.Conv2d(cin, 32, 5, 2, 2), nn.ReLU(), nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
        nn.Conv2d(64, 96, 3, 2, 1), nn.ReLU(), nn.Conv2d(96, 128, 3, 2, 1), nn.ReLU(),
        nn.Flatten(), nn.LazyLinear(256), nn.ReLU(), nn.Linear(256, 21))

def inp_goal(x):  # current + goal, acting pairs only
    am = x.goals.action_mask
    return torch.cat([x.current[am], x.goal[am]], 1)
def inp_ctx(x):
    c = x.context
    return torch.cat([c.flatten(1, 2), x.goal], 1)
from lerobot_safernav.image_encoders import make_image_encoder
def conv_gap(cin):
    return nn.Sequential(
        nn.Conv2d(cin, 32, 5, 2, 2), nn.ReLU(), nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
        nn.Conv2d(64, 96, 3, 2, 1), nn.ReLU(), nn.Conv2d(96, 128, 3, 2, 1), nn.ReLU(),
        nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(128, 256), nn.ReLU(), nn.Linear(256, 21))
class MN(nn.Module):
    def __init__(self, flat):
        super().__init__(); self.enc = make_image_encoder("mobilenet-v3-small", 6, 0.0); self.enc.set_batch_norm_momentum(0.1)
        self.flat = flat; self.head = nn.Sequential(nn.LazyLinear(256), nn.ReLU(), nn.Linear(256, 21))
    def forward(self, x):
        f = self.enc.extract_features(x).flatten(1) if self.flat else self.enc.pooled_features(x)
        return self.head(f)
models = {"cnn_flat": (conv_net(6), inp_goal), "cnn_gap": (conv_gap(6), inp_goal), "mnv3_gap": (MN(False), inp_goal), "mnv3_flat": (MN(True), inp_goal)}
heldout = []
for i, b in enumerate(heldout_windows(policy, Path("/work/train_work/heldout"), 160, 1)):
    b = pre(b); torch.manual_seed(1 + i); heldout.append(training_inputs(b, cfg))
for m, f in models.values():
    m(f(heldout[0]))  # materialize lazy
opts = {k: torch.optim.AdamW(m.parameters(), 1e-3) for k, (m, f) in models.items()}

def run(m, f, x):
    out = m(f(x)); return out[:, :1], waypoints_from_head(out[:, 1:], 5)

@torch.no_grad()
def evaluate():
    res = {}
    for k, (m, f) in models.items():
        m.eval(); A, T = [], []
        for x in heldout:
            d, a = run(m, f, x); A.append(a); T.append(x.labels[x.goals.action_mask])
        a, t = torch.cat(A), torch.cat(T); mean = t.mean(0, keepdim=True)
        res[k] = dict(wp=((a - t) ** 2).mean().item(), wp_mean=((mean - t) ** 2).mean().item(),
                      lat=((a[..., 1] - t[..., 1]) ** 2).mean().item(), lat_mean=((mean[..., 1] - t[..., 1]) ** 2).mean().item())
        m.train()
    return res

step, t0, log = 0, time.time(), []
STEPS = int(os.environ.get("STEPS", "400"))
while step < STEPS:
    for batch in loader:
        batch = pre(batch)
        with torch.no_grad():
            torch.manual_seed(10_000 + step); x = training_inputs(batch, cfg)
        for k, (m, f) in models.items():
            d, a = run(m, f, x); am = x.goals.action_mask
            loss = F.mse_loss(a, x.labels[am])
            opts[k].zero_grad(); loss.backward(); opts[k].step()
        step += 1
        if step % 50 == 0:
            r = evaluate(); r["step"] = step; r["pairs"] = step * x.labels.shape[0]; r["acting"] = int(x.goals.action_mask.sum()); r["s"] = time.time() - t0
            log.append(r); print(json.dumps(r), flush=True)
        if step >= STEPS: break
json.dump(log, open("/work/tw20/probe/probe_pool.json", "w"), indent=1)
