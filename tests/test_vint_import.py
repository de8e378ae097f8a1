"""Starting ``vint`` and ``safernav`` from released-format ViNT checkpoints; the import CLI."""

import math
from pathlib import Path

import pytest
import torch
from conftest import make_safernav_config
from torch import nn
from torch.nn import functional as F
from vint_standin import RELEASED_NUM_TENSORS, write_released_format_checkpoint

from lerobot_safernav.checkpoints.import_command import main as import_main
from lerobot_safernav.checkpoints.vint_checkpoint import CheckpointMismatchError
from lerobot_safernav.policies.safernav.modeling_safernav import SaferNavPolicy
from lerobot_safernav.policies.vint.configuration_vint import ViNTConfig
from lerobot_safernav.policies.vint.modeling_vint import ViNTPolicy
from lerobot_safernav.schema import policy_features

UNUSED = ("decoder.sa_layer.", "obs_encoder._fc.", "goal_encoder._fc.")


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    path = tmp_path_factory.mktemp("vint") / "vint.pth"
    state = write_released_format_checkpoint(path, seed=3)
    return path, state


def vint_config(**overrides):
    inputs, outputs = policy_features(with_mask=False)
    return ViNTConfig(device="cpu", input_features=inputs, output_features=outputs, **overrides)


def reference_vint_forward(state, obs_img, goal_img, context_size=5, heads=4):
    """ViNT's forward written from its published code, on efficientnet_pytorch and torch modules
    filled with the checkpoint's tensors (independent of the project's modules)."""
    from efficientnet_pytorch import EfficientNet

    def encoder(prefix, channels):
        net = EfficientNet.from_name("efficientnet-b0", in_channels=channels)
        net.load_state_dict({k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)})
        return net.eval()

    def linear(prefix):
        layer = nn.Linear(*reversed(state[prefix + ".weight"].shape))
        layer.load_state_dict({"weight": state[prefix + ".weight"], "bias": state[prefix + ".bias"]})
        return layer

    def pooled(net, x):
        return net._dropout(net._avg_pooling(net.extract_features(x)).flatten(start_dim=1))

    obs_encoder, goal_encoder = encoder("obs_encoder.", 3), encoder("goal_encoder.", 6)
    layer = nn.TransformerEncoderLayer(512, heads, 2048, activation="gelu", batch_first=True, norm_first=True)
    decoder = nn.TransformerEncoder(layer, num_layers=4, enable_nested_tensor=False).eval()
    decoder.load_state_dict(
        {k[len("decoder.sa_decoder.") :]: v for k, v in state.items() if k.startswith("decoder.sa_decoder.")}
    )
    batch = obs_img.shape[0]
    obsgoal = torch.cat([obs_img[:, 3 * context_size :], goal_img], dim=1)
    goal_encoding = linear("compress_goal_enc")(pooled(goal_encoder, obsgoal)).unsqueeze(1)
    frames = torch.cat(torch.split(obs_img, 3, dim=1), dim=0)
    obs_encoding = linear("compress_obs_enc")(pooled(obs_encoder, frames))
    obs_encoding = obs_encoding.reshape(context_size + 1, -1, 512).transpose(0, 1)
    x = torch.cat([obs_encoding, goal_encoding], dim=1) + state["decoder.positional_encoding.pos_enc"]
    x = decoder(x).reshape(batch, -1)
    for i in range(5):
        x = F.relu(linear(f"decoder.output_layers.{i}")(x))
    dist = linear("dist_predictor.0")(x)
    action = linear("action_predictor.0")(x).reshape(batch, 5, 4)
    action = torch.cat([torch.cumsum(action[..., :2], dim=1), F.normalize(action[..., 2:], dim=-1)], dim=-1)
    return dist, action


def test_vint_policy_loads_every_released_tensor_and_matches_reference_forward(released):
    path, state = released
    policy = ViNTPolicy(vint_config(vint_checkpoint=str(path))).eval()
    loaded = {k.removeprefix("model.").removeprefix("backbone."): v for k, v in policy.state_dict().items()}
    used = [k for k in state if not k.startswith(UNUSED)]
    assert len(state) == RELEASED_NUM_TENSORS
    assert len(used) == RELEASED_NUM_TENSORS - 16 == len(loaded)
    assert all(torch.equal(loaded[k], state[k]) for k in used)
    assert policy.config.vint_checkpoint is None
    assert "assumed mha_num_attention_heads=4" in policy.config.initialized_from

    g = torch.Generator().manual_seed(0)
    context, goal = torch.randn(2, 6, 3, 64, 85, generator=g), torch.randn(2, 3, 64, 85, generator=g)
    with torch.no_grad():
        out = policy.model(context, goal)
        dist, action = out.distance, out.action
        ref_dist, ref_action = reference_vint_forward(state, context.flatten(1, 2), goal)
    assert torch.allclose(dist, ref_dist, atol=1e-4, rtol=1e-5)
    assert torch.allclose(action, ref_action, atol=1e-5)
    # the head count matters although no shape shows it: 2 heads compute something else
    with torch.no_grad():
        _, two_heads = reference_vint_forward(state, context.flatten(1, 2), goal, heads=2)
    assert (two_heads - ref_action).abs().max() > 1e-3


README = Path(__file__).resolve().parents[1] / "README.md"


def readme_module_origins() -> dict[str, tuple[str, bool]]:
    """The README's table of where SAFER-Nav's modules start: module -> (origin, trained), origin one
    of "vint", "copy", "scratch"."""
    lines = README.read_text().splitlines()
    start = lines.index("| module (`policy.model.`) | starts from | trained |") + 2
    rows = {}
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        origin = "scratch" if cells[1].startswith("scratch") else "copy" if "copy" in cells[1] else "vint"
        rows[cells[0].split("`")[1]] = (origin, not cells[2].startswith("no"))
    return rows


def test_safernav_modules_start_from_vint_a_copy_or_scratch_as_the_readme_says(released):
    """Issue 22 item 2: every SAFER-Nav tensor starts as the README's table says: the backbone is
    ViNT's (frozen), the segmentation encoder a copy of ViNT's observation encoder, everything else -
    the distance head included - a fresh initialization, not ViNT's heads."""
    path, state = released
    torch.manual_seed(7)
    policy = SaferNavPolicy(make_safernav_config(vint_checkpoint=str(path)))
    torch.manual_seed(7)
    fresh = SaferNavPolicy(make_safernav_config()).model.state_dict()  # the same draws, no checkpoint
    rows = readme_module_origins()
    assert set(rows) == {
        "backbone",
        "seg_branch.encoder",
        "seg_branch",
        "bridge",
        "seg_action_branch",
        "dist_head",
        "action_head",
    }
    trainable = {name for name, p in policy.model.named_parameters() if p.requires_grad}
    parameters = dict(policy.model.named_parameters())
    counts = dict.fromkeys(rows, 0)
    for key, tensor in policy.model.state_dict().items():
        module = max((m for m in rows if key.startswith(m + ".")), key=len)
        origin, trained = rows[module]
        counts[module] += 1
        if origin == "vint":
            assert torch.equal(tensor, state[key.removeprefix("backbone.")]), key
        elif origin == "copy":
            assert torch.equal(tensor, state["obs_encoder." + key.removeprefix("seg_branch.encoder.")]), key
        else:
            assert torch.equal(tensor, fresh[key]), key
        if key in parameters:
            assert (key in trainable) == trained, key
    assert all(counts.values()), counts
    assert counts["backbone"] == RELEASED_NUM_TENSORS - 16 - 4  # ViNT's heads and unused tensors left out
    # the distance head has ViNT's dist_predictor's shape, yet does not start from it
    head = policy.model.dist_head.weight
    assert head.shape == state["dist_predictor.0.weight"].shape
    assert not torch.equal(head, state["dist_predictor.0.weight"])


def test_two_layer_checkpoint_fails_naming_the_missing_keys(tmp_path):
    path = tmp_path / "vint2.pth"
    write_released_format_checkpoint(path, num_layers=2)
    with pytest.raises(CheckpointMismatchError) as error:
        ViNTPolicy(vint_config(vint_checkpoint=str(path)))
    message = str(error.value)
    assert "mha_num_attention_layers: checkpoint 2 vs config 4" in message
    assert len(error.value.missing) == 2 * 12
    assert "decoder.sa_decoder.layers.2.self_attn.in_proj_weight" in message
    assert "decoder.sa_decoder.layers.3.norm2.bias" in message
    assert str(path) in message


def test_mis_shaped_tensor_named_with_both_shapes(tmp_path, released):
    _, state = released
    bad = dict(state)
    bad["compress_goal_enc.weight"] = torch.zeros(256, 1280)
    path = tmp_path / "bad.pt"
    torch.save(bad, path)
    with pytest.raises(
        CheckpointMismatchError,
        match=r"compress_goal_enc.weight: checkpoint \[256, 1280\] vs model \[512, 1280\]",
    ):
        ViNTPolicy(vint_config(vint_checkpoint=str(path)))


def test_missing_checkpoint_file_is_named():
    with pytest.raises(FileNotFoundError, match="nowhere/vint.pth"):
        ViNTPolicy(vint_config(vint_checkpoint="./nowhere/vint.pth"))


def test_cli_converts_to_safetensors_and_writes_loadable_folders(tmp_path, released):
    path, state = released
    converted = tmp_path / "vint.safetensors"
    import_main([str(path), str(converted), "--as", "safetensors"])
    folder = tmp_path / "vint_policy"
    import_main([str(converted), str(folder), "--as", "vint"])
    assert {"config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"} <= {
        p.name for p in folder.iterdir()
    }
    reloaded = ViNTPolicy.from_pretrained(folder)
    assert torch.equal(
        reloaded.model.backbone.goal_encoder._conv_stem.weight, state["goal_encoder._conv_stem.weight"]
    )
    assert torch.equal(reloaded.model.action_predictor[0].bias, state["action_predictor.0.bias"])
    assert "vint.safetensors" in reloaded.config.initialized_from
    # a vint policy folder is itself a valid source for SAFER-Nav
    safernav = tmp_path / "safernav_policy"
    import_main([str(folder), str(safernav), "--as", "safernav"])
    start = SaferNavPolicy.from_pretrained(safernav)
    assert torch.equal(
        start.model.backbone.decoder.output_layers[4].weight, state["decoder.output_layers.4.weight"]
    )
    assert math.isclose(start.config.metric_waypoint_spacing, 0.255)


@pytest.fixture
def restore_root_logging():
    """The import CLI reconfigures the root logger (basicConfig(force=True)); put it back afterwards."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def _stderr_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def test_cli_errors_are_one_line_with_exit_2_and_debug_shows_them(tmp_path, capsys, restore_root_logging):
    """Item 9: a missing file and a checkpoint that does not fit are one line each, naming the file."""
    with pytest.raises(SystemExit) as stop:
        import_main(["./nowhere/vint.pth", str(tmp_path / "out")])
    assert stop.value.code == 2
    assert _stderr_lines(capsys) == [
        "safernav-import-vint: error: ViNT checkpoint './nowhere/vint.pth' does not exist "
        "[--debug shows the traceback]"
    ]
    path = tmp_path / "vint2.pth"
    write_released_format_checkpoint(path, num_layers=2)
    with pytest.raises(SystemExit) as stop:
        import_main([str(path), str(tmp_path / "out2")])
    assert stop.value.code == 2
    lines = [line for line in _stderr_lines(capsys) if "error:" in line]
    assert lines == [
        f"safernav-import-vint: error: checkpoint {path} does not fit the model: 24 missing, 0 unexpected, "
        "0 mis-shaped tensors (first: decoder.sa_decoder.layers.2.linear1.bias); Architecture differences: "
        "mha_num_attention_layers: checkpoint 2 vs config 4; check that it is a ViNT checkpoint of the "
        "configured architecture (--debug lists every key) [--debug shows the traceback]"
    ]
    with pytest.raises(CheckpointMismatchError, match="mha_num_attention_layers: checkpoint 2 vs config 4"):
        import_main([str(path), str(tmp_path / "out3"), "--debug"])


def test_cli_info_lines_are_shown(tmp_path, released, capsys, restore_root_logging):
    """Item 9: the INFO lines (tensors loaded and skipped) reach stderr although lerobot installed a
    root handler before the CLI's logging.basicConfig."""
    path, _ = released
    import_main([str(path), str(tmp_path / "vint_policy"), "--as", "vint"])
    err = capsys.readouterr().err
    assert f"{path}: loading {RELEASED_NUM_TENSORS - 16} tensors, skipped 16 known-unused tensors" in err
    assert f"initialized from {path} (ViNT backbone and heads" in err
