"""Load a trained checkpoint as a user would (by path or Hub id, fresh process) and measure its offline
waypoint error on a SAFER-Nav dataset: goals k steps ahead, the 5 predicted waypoints against the
recorded ones, in metres.

    python -m lerobot_safernav.checkpoints.check_checkpoint outputs/demo/train/checkpoints/last/pretrained_model --dataset outputs/demo/data
"""

from __future__ import annotations

import argparse
import json
import logging

import torch

import lerobot_safernav
from lerobot_safernav import schema

# the policy types and processor steps (a console script imported the package with them deferred)
lerobot_safernav.register()


def load_policy(path_or_repo: str, device: str = "cpu"):
    """Policy (eval mode, on ``device``) and its saved pre/post-processors, as LeRobot's own scripts
    load them. A checkpoint saved without processors (``policy.save_pretrained`` from Python) gets
    fresh ones from its config, with a warning: the navigation processors hold no fitted state (their
    normalization is identity, the model scales actions by the metric spacing itself), so nothing is
    lost."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.processor.pipeline import ProcessorMigrationError

    from lerobot_safernav.policies.configuration_navigation import load_policy_config
    from lerobot_safernav.policies.modeling_navigation import NavigationPolicy

    config = load_policy_config(path_or_repo)
    config.device = "cpu"
    policy_class = get_policy_class(config.type)
    if not issubclass(policy_class, NavigationPolicy):
        raise ValueError(
            f"'{path_or_repo}' is a '{config.type}' policy; lerobot-safernav runs its navigation policies "
            "(safernav, vint, gnm, nomad)"
        )
    policy = policy_class.from_pretrained(path_or_repo, config=config)
    policy.config.device = device
    overrides = {"device_processor": {"device": device}}
    try:
        pre, post = make_pre_post_processors(
            policy.config, pretrained_path=path_or_repo, preprocessor_overrides=overrides
        )
    except ProcessorMigrationError:
        logging.warning(
            "%s has no policy_preprocessor.json / policy_postprocessor.json; using the %s processors "
            "built from its config",
            path_or_repo,
            config.type,
        )
        pre, post = make_pre_post_processors(policy.config)
    return policy.to(device).eval(), pre, post


@torch.no_grad()
def offline_waypoint_error(
    policy, pre, dataset_root: str, *, goal_offset: int = 5, max_samples: int = 16
) -> dict:
    """Mean L2 error (m) of the predicted waypoints for goals ``goal_offset`` steps ahead, and the mean
    predicted distance, over frames with a full context and horizon."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("local/check", root=dataset_root)
    context = policy.config.context_size
    errors, distances = [], []
    episodes = dataset.meta.episodes
    for ep in range(dataset.meta.total_episodes):
        start, end = int(episodes["dataset_from_index"][ep]), int(episodes["dataset_to_index"][ep])
        for t in range(start + context, end - max(goal_offset, schema.HORIZON), 7):
            policy.reset()
            goal = dataset[t + goal_offset][schema.IMAGE_KEY]
            for k in range(t - context, t + 1):
                frame = dataset[k]
                batch = pre(
                    {
                        schema.IMAGE_KEY: frame[schema.IMAGE_KEY],
                        schema.MASK_KEY: frame[schema.MASK_KEY],
                        schema.GOAL_IMAGE_KEY: goal,
                    }
                )
                if k < t:  # older context frames only enter the history; one forward at the current frame
                    streams = [batch[schema.IMAGE_KEY]] + (
                        [batch[schema.MASK_KEY]] if policy.config.uses_masks else []
                    )
                    policy.history.push(tuple(streams))
            chunk = policy.predict_action_chunk(batch)
            truth = dataset[t][schema.ACTION_KEY].reshape(schema.HORIZON, 4)
            errors.append((chunk[0, :, :2] - truth[:, :2]).norm(dim=-1).mean().item())
            distances.append(policy.last_distance.item())
            if len(errors) >= max_samples:
                break
        if len(errors) >= max_samples:
            break
    return {
        "samples": len(errors),
        "goal_offset": goal_offset,
        "waypoint_error_m": sum(errors) / len(errors),
        "predicted_distance": sum(distances) / len(distances),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="pretrained_model folder or Hub repo id")
    parser.add_argument("--dataset", required=True, help="root of a SAFER-Nav LeRobotDataset")
    parser.add_argument("--goal-offset", type=int, default=5)
    args = parser.parse_args(argv)
    policy, pre, _ = load_policy(args.checkpoint)
    trainable = sum(p.numel() for p in policy.get_optim_params())
    total = sum(p.numel() for p in policy.parameters())
    print(
        f"loaded '{policy.config.type}' from {args.checkpoint}: {total:,} parameters, {trainable:,} trainable"
    )
    print(
        json.dumps(offline_waypoint_error(policy, pre, args.dataset, goal_offset=args.goal_offset), indent=2)
    )


if __name__ == "__main__":
    main()
