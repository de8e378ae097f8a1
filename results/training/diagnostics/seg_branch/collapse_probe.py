"""usage: collapse_probe.py <safernav checkpoint> <held-out box data> [fresh]

Where does the seg branch's input dependence vanish? Spread across held-out contexts at each stage."""
import sys
import importlib.util
from pathlib import Path
import torch
spec = importlib.util.spec_from_file_location("sp_data", Path(__file__).with_name("seg_probe_data.py")); d = importlib.util.module_from_spec(spec); spec.loader.exec_module(d)
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
from lerobot_safernav.policies.safernav.modeling_safernav import one_hot_masks
policy, _, _ = load_policy(sys.argv[1]); m = policy.model.eval()
if len(sys.argv) > 3 and sys.argv[3] == "fresh":
    from lerobot_safernav.policies.safernav.modeling_safernav import SegmentationBranch, SegOnlyActionBranch
    torch.manual_seed(0); m.seg_branch = SegmentationBranch(policy.config).eval(); m.seg_action_branch = SegOnlyActionBranch(policy.config).eval()
br = m.seg_branch
_, held = d.load(sys.argv[1], 16, sys.argv[2], sys.argv[2])  # argv[2]: held-out box data
b = held[0]; w = b["window_masks"].flatten(0, 1)
def spread(name, x):  # x: (N, ...) -> mean over features of the std across N, relative to the mean abs
    x = x.flatten(1).float(); print(f"{name:28s} shape {tuple(x.shape)} std-across-inputs {x.std(0).mean().item():.4g}  mean|x| {x.abs().mean().item():.4g}")
with torch.no_grad():
    spread("masks", w)
    a = br.adapter(one_hot_masks(w)); spread("adapter", a)
    f = br.encoder.extract_features(a); spread("encoder features", f)
    tok = br.encode_frames(w); spread("frame tokens (projected)", tok)
    windows, frames = b["window_masks"].shape[:2]
    per = tok.reshape(windows, frames, br.grid_tokens, -1)[:, b["slots"]].flatten(0, 1)
    ref = br.refine(per); spread("refined tokens", ref)
    s = m.seg_action_branch(ref); spread("seg action", s); spread("safe target", b["target"])
print(type(br.encoder).__name__, [n for n, _ in br.encoder.named_children()])
