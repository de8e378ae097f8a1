"""Contexts of SAFER-Nav training windows with their safe targets, for the probes beside this file."""
import importlib.util
from pathlib import Path
import torch
import lerobot_safernav
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
from lerobot_safernav.policies.policy_common import training_inputs
from lerobot_safernav.safety.safe_target import analyze_obstacles, safe_target
spec = importlib.util.spec_from_file_location("lc", Path(__file__).resolve().parents[4] / "scripts" / "learning_curve.py"); lc = importlib.util.module_from_spec(spec); spec.loader.exec_module(lc)

def load(checkpoint, pool, train_root, heldout_root):
    """``pool`` windows of the training data and 160 of the held-out data, prepared per context."""
    global cfg, params, k, pre
    policy, pre, _ = load_policy(checkpoint)
    cfg, params = policy.config, policy.safe_params
    k = cfg.goals_per_context
    train = prepare(lc.heldout_windows(policy, Path(train_root), pool, 1), 0)
    held = prepare(lc.heldout_windows(policy, Path(heldout_root), 160, 0), 100)
    return train, held

def prepare(batches, seed):
    out = []
    for i, raw in enumerate(batches):
        b = pre(dict(raw)); torch.manual_seed(seed + i)
        inputs = training_inputs(b, cfg)
        t = safe_target(inputs.labels, analyze_obstacles(inputs.masks[:, :, 0], params), params,
                        cfg.metric_waypoint_spacing, cfg.fps, cfg.safe_lateral_clamp)
        keep = inputs.goals.valid[::k] & inputs.goals.action_mask[::k]
        out.append(dict(window_masks=inputs.window_masks, slots=inputs.per_context_slots(), target=t.actions[::k],
                        offset=t.offset[::k], required=t.required[::k], label=inputs.labels[::k], keep=keep))
    return out

