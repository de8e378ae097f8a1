"""Can SAFER-Nav's segmentation branch fit the safe target at all? Train the study's SAFER-Nav-on-GNM
checkpoint further on ONE fixed batch of 16 box windows (4 x 2 pairs each) for STEPS AdamW steps at LR and
print its loss terms: a branch that cannot overfit one batch is broken, one that can is under-trained.

    PYTHONPATH=<checkout> HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 python overfit_seg.py CKPT DATASET_ROOT STEPS LR
"""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "scripts"))
from learning_curve import heldout_windows  # noqa: E402

from lerobot_safernav.checkpoints.check_checkpoint import load_policy  # noqa: E402

checkpoint, root, steps, lr = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
torch.set_num_threads(1)
policy, pre, _ = load_policy(checkpoint)
batch = pre(heldout_windows(policy, root, 16, seed=0)[0])
policy.train()
optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=lr)
for step in range(steps + 1):
    torch.manual_seed(0)  # the same goal draws every step: one fixed set of pairs
    loss, info = policy.forward(batch)
    if step % 25 == 0:
        keys = ("loss", "loss_dist", "loss_action", "loss_safe_mse", "loss_dir", "avoid_fraction")
        print(step, " ".join(f"{k} {float(info[k]):.4f}" for k in keys if k in info), flush=True)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
