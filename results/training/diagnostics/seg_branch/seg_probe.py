"""usage: [FIX=ln|bn|bnconv|noxf|flat|cellbn|cellbn_noxf] [THREADS=2] seg_probe.py <safernav checkpoint> <lrs, comma-separated> <steps> <windows>
    <training data> <held-out data>   [ENC_LR=<multiple of lr for the adapter and encoder; 0 frozen>]

Can SAFER-Nav's segmentation branch learn the safe target from the masks alone? Fresh seg branch +
seg-only head trained on data_boxes windows (a fixed pool), held-out on the held-out box runs."""
import sys, time, json, importlib.util
from pathlib import Path
import torch
import lerobot_safernav
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
from lerobot_safernav.policies.policy_common import training_inputs
from lerobot_safernav.policies.safernav.modeling_safernav import SegmentationBranch, SegOnlyActionBranch
from lerobot_safernav.safety.safe_target import analyze_obstacles, safe_target, directional_hinge

spec = importlib.util.spec_from_file_location("sp_data", Path(__file__).with_name("seg_probe_data.py")); d = importlib.util.module_from_spec(spec); spec.loader.exec_module(d)
torch.set_num_threads(int(__import__("os").environ.get("THREADS", "1")))
policy, pre, _ = load_policy(sys.argv[1])
lrs = [float(x) for x in sys.argv[2].split(",")]
steps = int(sys.argv[3]); pool = int(sys.argv[4])
cfg, params = policy.config, policy.safe_params
k = cfg.goals_per_context

t0 = time.time()
train, held = d.load(sys.argv[1], pool, sys.argv[5], sys.argv[6])
print(f"data {time.time()-t0:.0f}s; train contexts {sum(int(b['keep'].sum()) for b in train)}, held {sum(int(b['keep'].sum()) for b in held)}", flush=True)

def run(branch, head, b):
    w = b["window_masks"]; windows, frames = w.shape[:2]
    if __import__("os").environ.get("FIX", "").startswith("cellbn"):  # each grid cell's channels standardized over the batch, as the ridge does
        from lerobot_safernav.policies.safernav.modeling_safernav import one_hot_masks
        f = branch.encoder.extract_features(branch.adapter(one_hot_masks(w.flatten(0, 1))))
        f = torch.nn.functional.adaptive_avg_pool2d(f, branch.grid_size).flatten(2).transpose(1, 2)
        f = branch.cell_norm(f.flatten(1)).reshape(f.shape)
        per_frame = branch.projection(f).reshape(windows, frames, branch.grid_tokens, -1)
    else:
        per_frame = branch.encode_frames(w.flatten(0, 1)).reshape(windows, frames, branch.grid_tokens, -1)
    if __import__("os").environ.get("FIX") == "cellbn_noxf":
        from lerobot_safernav.policies.safernav.modeling_safernav import waypoints_from_head
        return waypoints_from_head(head.head(per_frame[:, b["slots"]].flatten(0, 1).flatten(1, 2).mean(1)), head.horizon)
    if __import__("os").environ.get("FIX") == "noxf":  # no transformer, no attention pool: the head on the tokens' mean
        from lerobot_safernav.policies.safernav.modeling_safernav import waypoints_from_head
        return waypoints_from_head(head.head(per_frame[:, b["slots"]].flatten(0, 1).flatten(1, 2).mean(1)), head.horizon)
    if __import__("os").environ.get("FIX") == "flat":  # no transformer: the 24 tokens concatenated, a linear layer, the head
        from lerobot_safernav.policies.safernav.modeling_safernav import waypoints_from_head
        return waypoints_from_head(head.head(branch.flat(per_frame[:, b["slots"]].flatten(0, 1).flatten(1))), head.horizon)
    return head(branch.refine(per_frame[:, b["slots"]].flatten(0, 1)))

@torch.no_grad()
def evaluate(branch, head):
    branch.eval(); head.eval()
    rows = {key: [] for key in ("seg", "target", "label", "req")}
    for b in held:
        seg = run(branch, head, b); keep = b["keep"]
        rows["seg"].append(seg[keep]); rows["target"].append(b["target"][keep]); rows["label"].append(b["label"][keep]); rows["req"].append(b["required"][keep])
    g = {key: torch.cat(v) for key, v in rows.items()}; req = g["req"].bool()
    res = {}
    for name, sel in (("avoid", req), ("other", ~req)):
        seg, target, label = g["seg"][sel], g["target"][sel], g["label"][sel]
        res[f"{name}_safe_mse"] = ((seg - target) ** 2).mean().item()
        res[f"{name}_safe_mse_mean"] = ((target.mean(0, keepdim=True) - target) ** 2).mean().item()
        res[f"{name}_lat"] = ((seg[..., 1] - label[..., 1]) ** 2).mean().item()
        res[f"{name}_lat_mean"] = ((label[..., 1].mean(0, keepdim=True) - label[..., 1]) ** 2).mean().item()
    branch.train(); head.train()
    return {key: round(v, 4) for key, v in res.items()}

for lr in lrs:
    torch.manual_seed(0)
    branch, head = SegmentationBranch(cfg), SegOnlyActionBranch(cfg)
    if __import__("os").environ.get("FIX") == "bnconv":  # conv4 with a BatchNorm after every convolution
        layers = []
        for layer in branch.encoder.features:
            layers.append(layer)
            if isinstance(layer, torch.nn.Conv2d):
                layers.append(torch.nn.BatchNorm2d(layer.out_channels))
        branch.encoder.features = torch.nn.Sequential(*layers)
    if __import__("os").environ.get("FIX", "").startswith("cellbn"):
        branch.cell_norm = torch.nn.BatchNorm1d(branch.grid_tokens * branch.encoder.map_channels)
    if __import__("os").environ.get("FIX") == "flat":
        branch.flat = torch.nn.Linear(24 * cfg.obs_encoding_size, cfg.obs_encoding_size)
    if __import__("os").environ.get("FIX") == "ln":  # unit-scale frame tokens before the positional encodings
        branch.projection = torch.nn.Sequential(branch.projection, torch.nn.LayerNorm(cfg.obs_encoding_size))
    if __import__("os").environ.get("FIX") == "bn":  # channels standardized over the batch's tokens
        class TokenBatchNorm(torch.nn.BatchNorm1d):
            def forward(self, x):
                return super().forward(x.transpose(1, 2)).transpose(1, 2)
        branch.projection = torch.nn.Sequential(branch.projection, TokenBatchNorm(cfg.obs_encoding_size))
    # ENC_LR: the adapter's and the encoder's learning rate as a multiple of lr (0: frozen at init, as the ridge's features)
    enc_scale = float(__import__("os").environ.get("ENC_LR", "1"))
    enc = list(branch.adapter.parameters()) + list(branch.encoder.parameters())
    rest = [p for p in list(branch.parameters()) + list(head.parameters()) if all(p is not q for q in enc)]
    groups = [{"params": rest}] + ([{"params": enc, "lr": lr * enc_scale}] if enc_scale > 0 else [])
    if enc_scale == 0:
        for p in enc:
            p.requires_grad_(False)
    opt = torch.optim.AdamW(groups, lr=lr, weight_decay=1e-2)
    t0 = time.time(); losses = []
    for step in range(1, steps + 1):
        b = train[(step - 1) % len(train)]
        seg = run(branch, head, b); keep = b["keep"].float()
        mse = (((seg - b["target"]) ** 2).mean(dim=(1, 2)) * keep).sum() / keep.sum()
        hinge = ((directional_hinge(seg, b["offset"], cfg.hinge_margin) * b["required"].float()) * keep).sum() / keep.sum()
        loss = mse + cfg.hinge_weight * hinge
        opt.zero_grad(); loss.backward(); torch.nn.utils.clip_grad_norm_([p for p in list(branch.parameters()) + list(head.parameters()) if p.requires_grad], 10.0); opt.step()
        losses.append(mse.item())
        if step % (steps // 4) == 0:
            print(json.dumps({"lr": lr, "step": step, "train_mse": round(sum(losses[-20:]) / 20, 4), "s_per_step": round((time.time() - t0) / step, 2), **evaluate(branch, head)}), flush=True)
