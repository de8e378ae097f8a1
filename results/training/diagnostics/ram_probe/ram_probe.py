"""RAM probe: which lever moves the waypoints off the mean? Frames decoded once into memory, pairs
drawn i.i.d. over anchors (ViNT's rule, positives 1..20, action loss for 1..9), many optimizer steps.
MODEL=early (6 ctx + goal stacked, 0.3M CNN) | vint_mnv3 (the package's ViNTModel, MobileNetV3-Small)
| vint_tiny (ViNTModel on a tiny per-frame CNN)."""
import glob, io, json, os, sys, time
import numpy as np, pandas as pd, torch
from torch import nn
from torch.nn import functional as F
from PIL import Image
torch.set_num_threads(int(os.environ.get("THREADS", "1")))
MODEL = os.environ.get("MODEL", "early"); STEPS = int(os.environ.get("STEPS", "3000"))
BATCH = int(os.environ.get("BATCH", "64")); LR = float(os.environ.get("LR", "1e-3"))
P, HOR, MAXG, SP = 5, 5, 20, 0.2
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1); STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)

def load(root):
    dfs = [pd.read_parquet(f, columns=["observation.image", "action", "episode_index"]) for f in sorted(glob.glob(f"{root}/data/*/*.parquet"))]
    df = pd.concat(dfs, ignore_index=True)
    img = np.stack([np.asarray(Image.open(io.BytesIO(d["bytes"])).convert("RGB")) for d in df["observation.image"]])
    act = np.stack(df.action.values).reshape(-1, 5, 4).astype(np.float32)
    ep = df.episode_index.values
    return torch.from_numpy(img).permute(0, 3, 1, 2).contiguous(), torch.from_numpy(act), torch.from_numpy(ep)

def anchors(ep):
    n = len(ep); idx = np.arange(n)
    start = np.zeros(n, int); end = np.zeros(n, int)
    for e in np.unique(ep):
        m = np.where(ep == e)[0]; start[m] = m[0]; end[m] = m[-1]
    ok = (idx - start >= P) & (end - idx >= HOR)
    return torch.from_numpy(idx[ok]), torch.from_numpy(end)

def pairs(data, ok, end, n, g):
    img, act, ep = data
    a = ok[torch.randint(len(ok), (n,), generator=g)]
    left = torch.clamp(end[a] - a, max=MAXG)
    off = 1 + (torch.rand(n, generator=g) * left).long()
    ctx = a[:, None] + torch.arange(-P, 1)[None]
    x = lambda t: (img[t].float() / 255 - MEAN) / STD
    lab = act[a].clone(); lab[..., :2] /= SP
    return x(ctx), x(a + off), off.float(), lab, (off < 10)

class Early(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(21, 32, 5, 2, 2), nn.ReLU(), nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(64, 96, 3, 2, 1), nn.ReLU(), nn.Conv2d(96, 128, 3, 2, 1), nn.ReLU(), nn.Flatten(),
            nn.LazyLinear(128), nn.ReLU(), nn.Linear(128, 21))
    def forward(self, ctx, goal):
        out = self.net(torch.cat([ctx.flatten(1, 2), goal], 1))
        return out[:, 0], out[:, 1:]

def head_to_wp(raw):
    w = raw.view(-1, HOR, 4); xy = torch.cumsum(w[..., :2], 1); ang = F.normalize(w[..., 2:], dim=-1)
    return torch.cat([xy, ang], -1)

class PackageViNT(nn.Module):
    def __init__(self, encoder):
        super().__init__()
        sys.path.insert(0, "/work/main")
        from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig
        from lerobot_safernav.policies.vint.modeling_vint import ViNTModel
        if encoder == "tiny":
            import lerobot_safernav.networks.vint_backbone as vb; sys.path.insert(0, "/work/tw20/probe"); from tiny_enc import TinyEncoder
            vb.make_image_encoder = lambda name, c, d: TinyEncoder(c, d, pool=bool(os.environ.get("POOL")))
            encoder = "mobilenet-v3-small"
        cfg = ViNTConfig(image_encoder=encoder, batch_norm_momentum=0.1, metric_waypoint_spacing=0.2, fps=1)
        if os.environ.get("NODROP"): cfg.mha_dropout = 0.0; cfg.encoder_dropout = 0.0
        self.m = ViNTModel(cfg)
    def forward(self, ctx, goal):
        o = self.m(ctx, goal); return o.distance[:, 0], o.action

t0 = time.time()
train = load("/work/tw20/turns400"); held = load("/work/train_work/heldout"); tecy = load("/work/tw20/tecy")
print("loaded", train[0].shape, held[0].shape, tecy[0].shape, f"{time.time()-t0:.0f}s", flush=True)
ok, end = anchors(train[2].numpy())
evalsets = {}
for name, d in (("heldout", held), ("tecy", tecy)):
    o, e = anchors(d[2].numpy()); evalsets[name] = [pairs(d, o, e, 256, torch.Generator().manual_seed(7 + i)) for i in range(4)]
model = Early() if MODEL == "early" else PackageViNT({"vint_mnv3": "mobilenet-v3-small", "vint_b0": "efficientnet-b0", "vint_tiny": "tiny"}[MODEL])
with torch.no_grad(): model(*evalsets["heldout"][0][:2])
print("params", sum(p.numel() for p in model.parameters()), flush=True)
opt = torch.optim.AdamW(model.parameters(), LR)

@torch.no_grad()
def evaluate():
    model.eval(); r = {}
    for name, sets in evalsets.items():
        D, DT, A, T = [], [], [], []
        for ctx, goal, dist, lab, am in sets:
            d, a = model(ctx, goal); d = d if a.dim() == 3 else d
            a = a if a.dim() == 3 else head_to_wp(a)
            D.append(d); DT.append(dist); A.append(a[am]); T.append(lab[am])
        d, dt, a, t = map(torch.cat, (D, DT, A, T)); m = t.mean(0, keepdim=True)
        r[name] = dict(dist=((d - dt) ** 2).mean().item(), dist_c=((dt - dt.mean()) ** 2).mean().item(),
                       wp=((a - t) ** 2).mean().item(), wp_mean=((m - t) ** 2).mean().item(),
                       lat=((a[..., 1] - t[..., 1]) ** 2).mean().item(), lat_mean=((m[..., 1] - t[..., 1]) ** 2).mean().item())
    model.train(); return r

g = torch.Generator().manual_seed(0); log = []
for step in range(1, STEPS + 1):
    ctx, goal, dist, lab, am = pairs(train, ok, end, BATCH, g)
    d, a = model(ctx, goal); a = a if a.dim() == 3 else head_to_wp(a)
    loss = 0.5 * 1e-2 * F.mse_loss(d, dist) + 0.5 * ((a - lab) ** 2).mean((1, 2))[am].mean()
    opt.zero_grad(); loss.backward(); opt.step()
    if step % 250 == 0:
        r = evaluate(); r.update(step=step, pairs=step * BATCH, s=round(time.time() - t0)); log.append(r)
        print(json.dumps(r), flush=True)
        json.dump(log, open(f"/work/tw20/probe/ram_{MODEL}{os.environ.get('TAG','')}.json", "w"), indent=1)
