"""Does a checkpoint's latent z carry the lateral offset its action head should predict?

    .venv/bin/python scripts/latent_probe.py <pretrained_model> --heldout <root> [<root> ...] [--windows 320]

On the held-out (context, goal) pairs the action loss applies to (drawn as ``learning_curve.py`` draws
them), it fits a ridge regression from z to the lateral coordinate of the 5th waypoint on 3 of every 4
pairs and reports its MSE on the rest, beside the action head's MSE and the label variance (network
units). A probe near the variance means z holds no lateral information, so the lever is what shapes z,
not the head or more steps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from learning_curve import heldout_windows  # noqa: E402  (this folder's script)

import lerobot_safernav  # noqa: E402, F401  (registers the policy types)
from lerobot_safernav.checkpoints.check_checkpoint import load_policy  # noqa: E402
from lerobot_safernav.policies.modeling_navigation import pair_latent  # noqa: E402
from lerobot_safernav.policies.policy_common import training_inputs  # noqa: E402


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--heldout", type=Path, nargs="+", required=True)
    parser.add_argument("--windows", type=int, default=320)
    args = parser.parse_args()
    policy, pre, _ = load_policy(args.checkpoint)
    policy.eval()
    latents, labels, heads = [], [], []
    for root in args.heldout:
        for index, batch in enumerate(heldout_windows(policy, root, args.windows, 1)):
            batch = pre(batch)
            torch.manual_seed(index)
            inputs = training_inputs(batch, policy.config)
            z = pair_latent(policy.model, inputs)
            action = policy.model.heads(z, None).action
            acting = inputs.goals.action_mask
            latents.append(z[acting])
            labels.append(inputs.labels[acting][:, -1, 1])
            heads.append(action[acting][:, -1, 1])
    z, label, head = (torch.cat(t).double() for t in (latents, labels, heads))
    fit = torch.arange(len(label)) % 4 != 0
    x = torch.cat([z, torch.ones(len(label), 1, dtype=z.dtype)], dim=1)
    ridge = 1e-3 * torch.eye(x.shape[1], dtype=x.dtype)
    weights = torch.linalg.solve(x[fit].T @ x[fit] + ridge, x[fit].T @ label[fit])
    test = ~fit
    probe = ((x[test] @ weights - label[test]) ** 2).mean().item()
    print(
        f"{args.checkpoint}: {len(label)} pairs; lateral of the last waypoint (network units): "
        f"head MSE {((head[test] - label[test]) ** 2).mean().item():.3f}, ridge probe on z {probe:.3f}, "
        f"label variance {label[test].var(unbiased=False).item():.3f}; head output std {head.std().item():.3f}, "
        f"label std {label.std().item():.3f}; z has {z.shape[1]} dims"
    )


if __name__ == "__main__":
    main()
