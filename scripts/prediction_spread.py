"""Has a checkpoint learned more than the mean? Its predictions' spread against the labels', on training
samples drawn as ``lerobot-train`` draws them (the checkpoint's own train_config.json, ViNT's goal
sampling), in eval mode.

    .venv/bin/python scripts/prediction_spread.py <run>/checkpoints/001000/pretrained_model [--samples 48]

Prints the loss terms, the per-step standard deviation across samples of the predicted and the labelled
waypoints (forward, lateral; network units), and the distance head against a constant prediction (MSE,
correlation). A network at the mean predictor has lateral spread near 0 and a distance MSE equal to the
constant's; the simulator study used it to say what limits its ViNT (README, "Simulator study").
"""

from __future__ import annotations

import argparse

import torch

import lerobot_safernav  # noqa: F401  (registers the policy types)
from lerobot_safernav.checkpoints.check_checkpoint import load_policy
from lerobot_safernav.policies.policy_common import training_inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="a pretrained_model folder written by lerobot-train")
    parser.add_argument("--samples", type=int, default=48)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.datasets.factory import make_dataset

    torch.manual_seed(args.seed)
    config = TrainPipelineConfig.from_pretrained(args.checkpoint)
    policy, pre, _ = load_policy(args.checkpoint)
    dataset = make_dataset(config)
    rows = torch.randint(len(dataset), (args.samples,)).tolist()
    items = [dataset[i] for i in rows]
    batch = {
        k: torch.stack([it[k] for it in items]) for k, v in items[0].items() if isinstance(v, torch.Tensor)
    }
    batch = pre(batch)
    with torch.no_grad():
        inputs = training_inputs(batch, policy.config)
        out = policy.training_outputs(inputs, batch)
        terms = policy.loss_terms(out, inputs)
    print("loss terms:", {k: round(v.item(), 4) for k, v in terms.items()})
    for name, axis in (("forward", 0), ("lateral", 1)):
        print(
            f"{name} std per step: predicted {out.action[..., axis].std(0).numpy().round(3)}, "
            f"labels {inputs.labels[..., axis].std(0).numpy().round(3)}"
        )
    label = inputs.goals.distance
    predicted = out.distance.reshape(label.shape)
    constant = ((label - label.mean()) ** 2).mean().item()
    mse = ((predicted - label) ** 2).mean().item()
    correlation = torch.corrcoef(torch.stack([predicted, label]))[0, 1].item()
    print(
        f"distance: MSE {mse:.1f} vs {constant:.1f} for a constant prediction, predicted std "
        f"{predicted.std().item():.2f}, correlation with the label {correlation:.2f}"
    )


if __name__ == "__main__":
    main()
