"""usage: ridge_probe.py <safernav checkpoint> <windows> <training data> <held-out data> [8x10 | 2x2 | conv4]

Do the context masks carry the safe target? Ridge regression from pooled masks (6 frames, 8x10 each)
to the safe target's waypoints, held out on the held-out box runs (same contexts as seg_probe.py)."""
import sys
import importlib.util, json
from pathlib import Path
import torch, torch.nn.functional as F
spec = importlib.util.spec_from_file_location("sp_data", Path(__file__).with_name("seg_probe_data.py")); d = importlib.util.module_from_spec(spec); spec.loader.exec_module(d)
train, held = d.load(sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4])
MODE = sys.argv[5] if len(sys.argv) > 5 else "8x10"
POOL = tuple(int(v) for v in MODE.split("x")) if "x" in MODE else None
if MODE == "conv4":
    from lerobot_safernav.policies.safernav.modeling_safernav import SegmentationBranch
    torch.manual_seed(0); BRANCH = SegmentationBranch(d.cfg).eval()
print("features", MODE)
def features(batches):
    xs, ys, ls, rs = [], [], [], []
    for b in batches:
        w = b["window_masks"]; ctx = w[:, b["slots"]].flatten(0, 1)  # (C, T, 1, H, W)
        if MODE == "conv4":  # a random-init seg encoder's 2x2 grid features, what the branch's tokens start from
            with torch.no_grad():
                a = BRANCH.adapter(torch.cat([ctx.flatten(0, 1), 1 - ctx.flatten(0, 1)], 1))
                pooled = F.adaptive_avg_pool2d(BRANCH.encoder.extract_features(a), 2).reshape(ctx.shape[0], -1)
        else:
            pooled = F.adaptive_avg_pool2d(ctx.flatten(0, 1), POOL).reshape(ctx.shape[0], -1)
        keep = b["keep"]
        xs.append(pooled[keep]); ys.append(b["target"][keep].flatten(1)); ls.append(b["label"][keep]); rs.append(b["required"][keep])
    return torch.cat(xs), torch.cat(ys), torch.cat(ls), torch.cat(rs)
xt, yt, _, _ = features(train); xh, yh, lh, rh = features(held)
mu, sd = xt.mean(0), xt.std(0) + 1e-3
xt, xh = (xt - mu) / sd, (xh - mu) / sd
xt1, xh1 = torch.cat([xt, torch.ones(len(xt), 1)], 1), torch.cat([xh, torch.ones(len(xh), 1)], 1)
for lam in (1e-4, 1e-2, 1.0, 10.0, 100.0):
    w = torch.linalg.solve(xt1.T @ xt1 + lam * torch.eye(xt1.shape[1]), xt1.T @ yt)
    ph = (xh1 @ w).reshape(-1, yh.shape[1] // 4, 4); th = yh.reshape(ph.shape)
    res = {"lambda": lam}
    for name, sel in (("avoid", rh.bool()), ("other", ~rh.bool())):
        res[f"{name}_safe_mse"] = round(((ph[sel] - th[sel]) ** 2).mean().item(), 4)
        res[f"{name}_safe_mse_mean"] = round(((th[sel].mean(0, keepdim=True) - th[sel]) ** 2).mean().item(), 4)
        res[f"{name}_lat"] = round(((ph[sel][..., 1] - lh[sel][..., 1]) ** 2).mean().item(), 4)
    print(json.dumps(res), flush=True)
