"""Pair expansion: C contexts per LeRobot window x G goals per context give the same loss and gradients
as the same pairs run one at a time through the unexpanded network path, and C = G = 1 is the first
version's single pair per window."""

import pytest
import torch
from lerobot.policies.factory import get_policy_class

from lerobot_safernav import schema
from lerobot_safernav.policies.goal_sampling import sample_goals, window_length
from lerobot_safernav.policies.policy_common import batch_seeded_randomness, context_labels, training_inputs

LAYOUT = {"contexts_per_window": 3, "goals_per_context": 2, "context_stride": 2}


def make_policy(kind: str, **overrides):
    size = (96, 96) if kind == "nomad" else schema.DEFAULT_IMAGE_SIZE
    inputs, outputs = schema.policy_features(*size, with_mask=kind == "safernav")
    policy_cls = get_policy_class(kind)
    extra = {"allow_random_backbone": True} if kind == "safernav" else {}
    torch.manual_seed(0)
    config = policy_cls.config_class(
        device="cpu", input_features=inputs, output_features=outputs, **extra, **overrides
    )
    return policy_cls(config)


def window_batch(config, windows: int = 2, seed: int = 3) -> dict[str, torch.Tensor]:
    """LeRobot-like windows: distinct frames, an obstacle in the masks, the second window 4 frames from
    its episode's start and the first near its end (padded as LeRobot pads)."""
    g = torch.Generator().manual_seed(seed)
    frames = len(config.window_delta_indices())
    height, width = config.image_height, config.image_width
    pad = torch.zeros(windows, frames, dtype=torch.bool)
    pad[0, config.context_size + 12 :] = True  # episode ends 11 frames after the first context
    pad[1, :2] = True  # starts inside the first context
    masks = torch.ones(windows, frames, 1, height, width, dtype=torch.float64)
    masks[:, ::2, :, height // 2 :, width // 4 : width // 2] = 0.0
    actions = len(config.action_delta_indices)
    images = torch.randn(windows, frames, 3, height, width, generator=g, dtype=torch.float64)
    images[1, :2] = images[1, 2]  # LeRobot repeats the episode's first frame before its start
    return {
        schema.IMAGE_KEY: images,
        schema.MASK_KEY: masks,
        f"{schema.IMAGE_KEY}_is_pad": pad,
        schema.ACTION_KEY: torch.randn(windows, actions, 20, generator=g, dtype=torch.float64) * 0.2,
        "episode_index": torch.arange(windows),
        "index": torch.arange(windows) * 500 + 50,
    }


def concatenated(outputs: list) -> object:
    first = outputs[0]
    fields = {k: v for k, v in vars(first).items() if isinstance(v, torch.Tensor)}
    return type(first)(**{k: torch.cat([getattr(o, k) for o in outputs]) for k in fields})


def one_pair_at_a_time(policy, batch):
    """The loss with every (context, goal) pair run alone through the unexpanded path: the network's
    full forward on that pair's context, goal and masks (NoMaD: its encoders, then one training draw
    for all pairs, as that draw is random)."""
    model = policy.model
    with batch_seeded_randomness(batch):
        inputs = training_inputs(batch, policy.config)
        pairs = inputs.goals.window.shape[0]
        masks = inputs.masks
        if policy.name == "nomad":
            tokens = [
                model.vision_encoder.context_tokens(inputs.context[i : i + 1], inputs.goal[i : i + 1])
                for i in range(pairs)
            ]
            obs, goal = (torch.cat(parts) for parts in zip(*tokens))
            out = model.training_forward(obs, goal, inputs.labels, policy.config.goal_mask_prob)
        else:
            out = concatenated(
                [
                    model(
                        inputs.context[i : i + 1],
                        inputs.goal[i : i + 1],
                        None if masks is None else masks[i : i + 1],
                    )
                    for i in range(pairs)
                ]
            )
    return policy.loss_terms(out, inputs)["loss"], inputs


@pytest.mark.slow  # float64 forward and backward of every pair, one at a time
@pytest.mark.parametrize(
    ("kind", "extra"),
    [
        ("vint", {}),
        ("safernav", {"freeze_backbone": False}),
        ("safernav", {}),
        ("nomad", {}),
        ("gnm", {"image_encoder": "conv4"}),
        ("safernav", {"backbone": "gnm", "image_encoder": "conv4"}),
        ("gnm", {"image_encoder": "conv4", "max_goal_behind": 3}),
    ],
    ids=[
        "vint",
        "safernav-trainable-backbone",
        "safernav-frozen-cached-tokens",
        "nomad",
        "gnm",
        "safernav-frozen-gnm-backbone",
        "gnm-goals-behind",
    ],
)
def test_expanded_loss_and_gradients_equal_the_pairs_one_at_a_time(kind, extra):
    policy = make_policy(kind, **LAYOUT, **extra).double()
    policy.eval()  # dropout off and BatchNorm on running statistics: a pair's output is its own
    batch = window_batch(policy.config)

    expanded, _ = policy.forward(batch)
    expanded.backward()
    grads = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    policy.zero_grad(set_to_none=True)

    reference, inputs = one_pair_at_a_time(policy, batch)
    reference.backward()
    assert inputs.goals.window.shape[0] == 2 * 3 * 2  # windows x contexts x goals
    assert inputs.goals.valid.any() and not inputs.goals.valid.all()  # both kinds of context occur
    torch.testing.assert_close(expanded, reference, rtol=1e-6, atol=1e-9)
    assert len(grads) > 10
    if policy.name == "safernav" and policy.config.freeze_backbone and policy.config.backbone == "vint":
        # 2 windows x 10 context frames, 2 of them the episode's first frame again: 18 dataset frames
        assert len(policy.frame_tokens) == 18
    for name, param in policy.named_parameters():
        if name in grads:
            torch.testing.assert_close(grads[name], param.grad, rtol=1e-6, atol=1e-9, msg=name)
        else:
            assert param.grad is None or param.grad.abs().max() == 0, name


@pytest.mark.parametrize("kind", ["vint", "safernav", "nomad", "gnm"])
def test_one_context_one_goal_is_one_pair_per_window_exactly(kind):
    """C = G = 1 (the default but for vint's): the same goals and loss as the single-pair path, in
    training mode (dropout and BatchNorm statistics drawn alike)."""
    policy = make_policy(kind, contexts_per_window=1, goals_per_context=1)
    policy.train()
    batch = {k: v.float() if v.is_floating_point() else v for k, v in window_batch(policy.config, 4).items()}
    assert (
        batch[schema.IMAGE_KEY].shape[1] == policy.config.context_size + 1 + policy.config.max_goal_distance
    )
    loss, _ = policy.forward(batch)
    with batch_seeded_randomness(batch):
        inputs = training_inputs(batch, policy.config)
        if kind == "nomad":
            out = policy.model.training_forward(
                *policy.model.vision_encoder.context_tokens(inputs.context, inputs.goal),
                inputs.labels,
                policy.config.goal_mask_prob,
            )
        else:
            out = policy.model(inputs.context, inputs.goal, inputs.masks)
    assert torch.equal(inputs.goals.window, torch.arange(4))
    assert torch.equal(inputs.context, batch[schema.IMAGE_KEY][:, : policy.config.context_size + 1])
    assert policy.loss_terms(out, inputs)["loss"].item() == loss.item()


def test_each_context_draws_its_goals_from_its_own_frames_ahead():
    p, goal_range, c, g, s = 5, 20, 4, 3, 3
    frames = window_length(p, goal_range, c, s)
    assert frames == p + (c - 1) * s + goal_range + 1
    pad = torch.zeros(3000, frames, dtype=torch.bool)
    pad[100:, p + 2 * s + 7 :] = True  # the episode ends 6 frames after context 2's current frame
    goals = sample_goals(
        pad,
        torch.arange(3000),
        context_size=p,
        horizon=5,
        max_goal_distance=goal_range,
        min_action_distance=0,
        max_action_distance=10,
        generator=torch.Generator().manual_seed(0),
        contexts_per_window=c,
        goals_per_context=g,
        context_stride=s,
    )
    assert goals.window.shape == (3000 * c * g,)
    positive = ~goals.is_negative
    offset = goals.source_frame - goals.current_frame
    assert torch.equal(goals.current_frame, p + s * goals.context)
    ending = goals.window >= 100
    for k, frames_left in enumerate([12, 9, 6]):
        mine = (goals.context == k) & positive
        assert offset[mine & ending].min() == 1 and offset[mine & ending].max() == frames_left
        assert offset[mine & ~ending].max() == goal_range  # the first 100 windows: every context keeps 0..20
        assert torch.equal(goals.distance[mine], offset[mine].float())
    # context 3 of an ending window has 3 frames left, fewer than the 5-step horizon
    assert goals.valid[(goals.context < 3) | ~ending].all()
    assert not goals.valid[(goals.context == 3) & ending].any()
    negative = goals.is_negative
    assert torch.all(goals.source_sample[negative] != goals.window[negative])
    assert torch.all(goals.distance[negative] == goal_range)


def test_goals_behind_are_the_contexts_own_frames_in_training_inputs():
    policy = make_policy("gnm", image_encoder="conv4", max_goal_behind=3, **LAYOUT)
    batch = window_batch(policy.config, windows=40)
    batch[f"{schema.IMAGE_KEY}_is_pad"][:] = False
    with batch_seeded_randomness(batch):
        inputs = training_inputs(batch, policy.config)
    goals = inputs.goals
    offset = goals.source_frame - goals.current_frame
    behind = ~goals.is_negative & (offset < 0)
    assert behind.sum() > 20 and offset[behind].min() == -3
    assert torch.equal(
        inputs.goal[behind], batch[schema.IMAGE_KEY][goals.window[behind], goals.source_frame[behind]]
    )
    assert torch.equal(goals.distance[behind], -offset[behind].float())
    assert not goals.action_mask[behind].any()


def test_labels_of_each_context_come_from_its_own_action_frame_and_chain_for_longer_horizons():
    from lerobot_safernav.policies.goal_sampling import action_offsets

    assert action_offsets(5, 3, 2) == [0, 2, 4]
    assert action_offsets(8, 3, 2) == [0, 2, 4, 5, 7, 9]  # NoMaD's 8 waypoints: frames t and t+5
    action = torch.arange(2 * 3 * 20, dtype=torch.float64).reshape(2, 3, 20)
    labels = context_labels({schema.ACTION_KEY: action}, 5, contexts=3, stride=2)
    assert torch.equal(labels, action.reshape(6, 5, 4))
