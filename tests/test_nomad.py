"""The ``nomad`` policy: the released-format import against a reference NoMaD written in the released
layout, the strict key matching, NoMaD's label chaining, EMA and loss, and seeded sampling."""

import numpy as np
import pytest
import torch
from nomad_reference import ReferenceNoMaD

from lerobot_safernav import schema
from lerobot_safernav.checkpoints.vint_checkpoint import CheckpointMismatchError
from lerobot_safernav.policies.nomad.configuration_nomad import NoMaDConfig
from lerobot_safernav.policies.nomad.modeling_nomad import NoMaDPolicy, ema_decay, waypoints_from_steps
from lerobot_safernav.policies.policy_common import chained_waypoints


def nomad_config(**overrides) -> NoMaDConfig:
    inputs, outputs = schema.policy_features(96, 96, with_mask=False)
    return NoMaDConfig(input_features=inputs, output_features=outputs, device="cpu", **overrides)


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    """A reference NoMaD with random weights, saved as nomad.pth is: a plain state_dict."""
    torch.manual_seed(0)
    reference = ReferenceNoMaD().eval()
    for module in reference.modules():  # GroupNorm/LayerNorm start at 1/0: randomize them too
        if isinstance(module, (torch.nn.GroupNorm, torch.nn.LayerNorm)):
            torch.nn.init.normal_(module.weight, 1.0, 0.1)
            torch.nn.init.normal_(module.bias, 0.0, 0.1)
    path = tmp_path_factory.mktemp("nomad") / "nomad.pth"
    torch.save(reference.state_dict(), path)
    return reference, path


def test_released_format_imports_and_matches_the_reference(released):
    reference, path = released
    policy = NoMaDPolicy(nomad_config(nomad_checkpoint=str(path))).eval()
    model = policy.model
    assert policy.config.nomad_checkpoint is None and str(path) in policy.config.initialized_from
    g = torch.Generator().manual_seed(1)
    context = torch.randn(3, 4, 3, 96, 96, generator=g)
    goal = torch.randn(3, 3, 96, 96, generator=g)
    goal_mask = torch.tensor([False, True, False])
    with torch.no_grad():
        expected = reference.vision_encoder(context.flatten(1, 2), goal, goal_mask)
        cond = model.vision_encoder.decode(*model.vision_encoder.context_tokens(context, goal), goal_mask)
        torch.testing.assert_close(cond, expected, atol=1e-5, rtol=0)
        unmasked = model.decode(*model.vision_encoder.context_tokens(context, goal))
        torch.testing.assert_close(unmasked[0], expected[0], atol=1e-5, rtol=0)
        assert (unmasked[1] - expected[1]).abs().max() > 1e-3  # the mask changes the condition
        sample = torch.randn(3, 8, 2, generator=g)
        for timestep in (0, 4, 9):
            noise = model.predict_noise(sample, torch.tensor([timestep]), expected)
            torch.testing.assert_close(
                noise, reference.noise_pred_net(sample, timestep, expected), atol=1e-5, rtol=0
            )
        torch.testing.assert_close(
            model.dist_pred_net(expected), reference.dist_pred_net(expected), atol=1e-5, rtol=0
        )
    # the EMA copy starts from the imported weights
    assert torch.equal(
        policy.ema.noise_pred_net.final_conv[1].weight, model.noise_pred_net.final_conv[1].weight
    )


def test_import_is_strict_and_names_the_keys(released, tmp_path):
    reference, _ = released
    state = reference.state_dict()
    broken = {k: v for k, v in state.items() if k != "dist_pred_net.network.4.bias"}
    broken["noise_pred_net.extra.weight"] = torch.zeros(1)
    path = tmp_path / "broken.pth"
    torch.save(broken, path)
    with pytest.raises(CheckpointMismatchError) as error:
        NoMaDPolicy(nomad_config(nomad_checkpoint=str(path)))
    assert error.value.missing == ["dist_pred_net.network.4.bias"]
    assert error.value.unexpected == ["noise_pred_net.extra.weight"]
    five = ReferenceNoMaD(context_size=5).state_dict()
    torch.save(five, tmp_path / "context5.pth")
    # the file's positional encoding records its context size: read when not given, refused when another is
    assert NoMaDPolicy(nomad_config(nomad_checkpoint=str(tmp_path / "context5.pth"))).config.context_size == 5
    with pytest.raises(
        ValueError,
        match=r"context5.pth records context_size=5 but --policy.context_size=3 was given; "
        "leave --policy.context_size out to take the checkpoint's",
    ):
        NoMaDPolicy(nomad_config(context_size=3, nomad_checkpoint=str(tmp_path / "context5.pth")))


def test_a_nomad_import_that_does_not_fit_names_nomad_and_the_keys_as_the_file_has_them(
    released, tmp_path, capsys
):
    """Issue 22 item 3: the CLI's line names the kind asked for (--as nomad) and the tensors by the
    released file's names (diffusion_policy's ``blocks.1``, ``2.conv``), not by the U-Net's port."""
    from lerobot_safernav.checkpoints.import_command import main

    reference, _ = released
    state = dict(reference.state_dict())
    gone = "noise_pred_net.down_modules.0.0.blocks.1.block.0.weight"
    resized = "noise_pred_net.up_modules.0.2.conv.weight"
    del state[gone]
    state[resized] = torch.zeros(128, 128, 3)  # the transposed convolution's kernel is 4
    path = tmp_path / "nomad_broken.pth"
    torch.save(state, path)
    with pytest.raises(SystemExit) as stop:
        main([str(path), str(tmp_path / "out"), "--as", "nomad"])
    assert stop.value.code == 2
    assert [line for line in capsys.readouterr().err.splitlines() if "error:" in line] == [
        f"safernav-import-vint: error: checkpoint {path} does not fit the model: 1 missing, 0 unexpected, "
        f"1 mis-shaped tensors (first: {gone}); check that it is a NoMaD checkpoint of the configured "
        "architecture (--debug lists every key) [--debug shows the traceback]"
    ]
    with pytest.raises(CheckpointMismatchError) as error:
        main([str(path), str(tmp_path / "out"), "--as", "nomad", "--debug"])
    assert error.value.kind == "NoMaD" and error.value.missing == [gone]
    assert error.value.mismatched == [(resized, (128, 128, 3), (128, 128, 4))]
    assert "conv2" not in str(error.value) and f"  {resized}: checkpoint [128, 128, 3]" in str(error.value)
    from lerobot_safernav.checkpoints.nomad_import import model_name, released_name

    assert all(released_name(model_name(key)) == key for key in reference.state_dict())


def test_the_import_cli_writes_a_nomad_policy_folder(released, tmp_path):
    from lerobot_safernav.checkpoints.check_checkpoint import load_policy
    from lerobot_safernav.checkpoints.import_command import main

    reference, path = released
    main([str(path), str(tmp_path / "nomad"), "--as", "nomad", "--metric-waypoint-spacing", "0.05"])
    policy, pre, post = load_policy(str(tmp_path / "nomad"))
    assert policy.name == "nomad" and policy.config.metric_waypoint_spacing == 0.05
    assert policy.config.input_features[schema.IMAGE_KEY].shape == (3, 96, 96)  # not the import's 64x85
    weight = reference.state_dict()["noise_pred_net.down_modules.0.2.conv.weight"]
    assert torch.equal(policy.model.noise_pred_net.down_modules[0][2].weight, weight)
    assert torch.equal(policy.ema.noise_pred_net.down_modules[0][2].weight, weight)


def test_chained_labels_equal_the_longer_horizon_from_the_poses():
    rng = np.random.default_rng(0)
    yaws = np.cumsum(rng.normal(0, 0.2, 30))
    positions = np.cumsum(np.stack([np.cos(yaws), np.sin(yaws)], 1) * 0.3, axis=0)
    five = torch.from_numpy(schema.future_waypoints(positions, yaws)).reshape(30, 20)
    t = np.arange(12)
    actions = torch.stack([five[t], five[t + 5]], dim=1)  # what action_delta_indices [0, 5] load
    chained = chained_waypoints(actions, 8)
    expected = torch.from_numpy(schema.future_waypoints(positions, yaws, horizon=8))[t]
    torch.testing.assert_close(chained, expected, atol=1e-5, rtol=0)
    assert nomad_config(contexts_per_window=1).action_delta_indices == [0, 5]
    # the default 8 contexts: each one's frame and the one 5 later
    assert nomad_config().action_delta_indices == list(range(0, 13))


def test_waypoints_are_the_cumulative_steps_with_their_heading():
    steps = torch.tensor([[[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]])
    waypoints = waypoints_from_steps(steps)
    torch.testing.assert_close(waypoints[0, :, :2], torch.tensor([[1.0, 0.0], [1.0, 2.0], [1.0, 2.0]]))
    torch.testing.assert_close(waypoints[0, :, 2:], torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]))


def test_ema_follows_nomads_decay():
    assert [ema_decay(n, 0.75) for n in (0, 1)] == [0.0, 0.0]
    assert ema_decay(2, 0.75) == pytest.approx(1 - 2**-0.75)
    assert ema_decay(10**9, 0.75) == 0.9999
    policy = NoMaDPolicy(nomad_config())
    weight, ema_weight = (
        policy.model.dist_pred_net.network[0].weight,
        policy.ema.dist_pred_net.network[0].weight,
    )
    for _ in range(2):  # the first two updates copy the weights
        with torch.no_grad():
            weight.add_(1.0)
        policy.update()
        assert torch.equal(ema_weight, weight)
    before = ema_weight.clone()
    with torch.no_grad():
        weight.add_(1.0)
    policy.update()
    decay = 1 - 2**-0.75
    torch.testing.assert_close(ema_weight, decay * before + (1 - decay) * weight)
    assert int(policy.ema_updates) == 3 and "ema_updates" in policy.state_dict()


def training_batch(batch_size=4, frames=24, seed=0):  # context_size 3: deltas -3..20
    g = torch.Generator().manual_seed(seed)
    window = torch.rand(batch_size, frames, 3, 96, 96, generator=g)
    pad = torch.zeros(batch_size, frames, dtype=torch.bool)
    steps = torch.tensor([[0.05, 0.0, 1.0, 0.0]]).repeat(5, 1)
    waypoints = steps.clone()
    waypoints[:, 0] = torch.arange(1, 6) * 0.05
    action = waypoints.reshape(1, 1, 20).repeat(batch_size, 2, 1)
    return {
        schema.IMAGE_KEY: window,
        f"{schema.IMAGE_KEY}_is_pad": pad,
        schema.ACTION_KEY: action,
        "index": torch.arange(batch_size),
        "episode_index": torch.arange(batch_size),
    }


def test_loss_is_nomads_and_trains_the_whole_network():
    # one pair per window: the hand-built batch below holds one context's window and labels
    policy = NoMaDPolicy(
        nomad_config(metric_waypoint_spacing=0.05, context_size=3, contexts_per_window=1, goals_per_context=1)
    )
    policy.train()
    loss, info = policy.forward(training_batch())
    assert set(info) >= {"loss_dist", "loss_diffusion", "goal_masked_fraction", "valid_fraction"}
    alpha = policy.config.alpha
    assert info["loss"] == pytest.approx(
        alpha * info["loss_dist"] + (1 - alpha) * info["loss_diffusion"], rel=1e-5
    )
    loss.backward()
    for module in (
        policy.model.noise_pred_net,
        policy.model.vision_encoder.obs_encoder,
        policy.model.dist_pred_net,
    ):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    assert all(p.grad is None for p in policy.ema.parameters())
    again, info_again = policy.forward(training_batch())  # batch-seeded draws: the same loss
    assert info_again["loss"] == pytest.approx(info["loss"], rel=1e-6)


def test_sampling_is_seeded_and_returns_metric_waypoints():
    policy = NoMaDPolicy(nomad_config(metric_waypoint_spacing=0.05)).eval()
    g = torch.Generator().manual_seed(3)
    obs = {
        schema.IMAGE_KEY: torch.rand(2, 3, 96, 96, generator=g),
        schema.GOAL_IMAGE_KEY: torch.rand(2, 3, 96, 96, generator=g),
    }
    torch.manual_seed(0)
    first = policy.select_action(obs)
    policy.reset()
    torch.manual_seed(0)
    second = policy.select_action(obs)
    policy.reset()
    torch.manual_seed(1)
    other = policy.select_action(obs)
    assert first.shape == (2, 20) and torch.equal(first, second) and not torch.equal(first, other)
    torch.testing.assert_close(other.reshape(2, 5, 4), policy.last_samples[:, 0, :5])  # the last call
    assert policy.last_samples.shape == (2, 8, 8, 4) and policy.last_distance.shape == (2,)
    steps = policy.last_samples[..., :2].diff(
        dim=2, prepend=torch.zeros_like(policy.last_samples[..., :1, :2])
    )
    lows, highs = torch.tensor([-2.5, -4.0]) * 0.05, torch.tensor([5.0, 4.0]) * 0.05
    assert bool(
        ((steps >= lows - 1e-6) & (steps <= highs + 1e-6)).all()
    )  # clip_sample keeps steps in the stats' range


def test_a_dataset_too_small_for_96x96_is_refused():
    from types import SimpleNamespace

    features = schema.dataset_features(64, 85, 0.255, schema.mask_source_record("simulator"))
    meta = SimpleNamespace(repo_id="local/small", features=features, fps=4)
    with pytest.raises(ValueError, match="stores 85x64 frames, smaller than NoMaD's 96x96 input"):
        NoMaDPolicy(nomad_config(), dataset_meta=meta)


def test_the_saved_config_lists_the_96x96_input_it_reads_from_a_128x96_dataset(tmp_path):
    """Issue 22 item 4: built by LeRobot's make_policy on a dataset stored at 128x96, the saved
    config.json lists the 96x96 frames the observation step resizes to and the network reads."""
    import json
    from types import SimpleNamespace

    from lerobot.policies.factory import make_policy

    from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors

    features = schema.dataset_features(96, 128, 0.255, schema.mask_source_record("simulator"))
    meta = SimpleNamespace(repo_id="local/stored_128x96", features=features, fps=4)
    policy = make_policy(NoMaDConfig(device="cpu", metric_waypoint_spacing=0.255), ds_meta=meta)
    policy.save_pretrained(tmp_path / "nomad")
    saved = json.loads((tmp_path / "nomad" / "config.json").read_text())["input_features"]
    assert saved == {schema.IMAGE_KEY: {"type": "VISUAL", "shape": [3, 96, 96]}}
    pre, _ = make_navigation_pre_post_processors(policy.config)
    read = pre({schema.IMAGE_KEY: torch.rand(3, 96, 128), schema.GOAL_IMAGE_KEY: torch.rand(3, 96, 128)})
    assert tuple(read[schema.IMAGE_KEY].shape[1:]) == tuple(saved[schema.IMAGE_KEY]["shape"])
