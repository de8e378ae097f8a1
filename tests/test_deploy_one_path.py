"""One inference path: a camera frame reaches the network as the same bits through training's
preprocessing (dataset conversion, LeRobot's loading, the policy's preprocessor, ``select_action``),
``select_action`` on the live frame, ``Navigator.step``, ``safernav-replay`` and the ROS 2 node's
camera callback."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from PIL import Image
from test_deploy_ros2 import raw_msg
from torchvision.transforms import ToTensor

from dataset_conversion.pipeline import FrameOptions, process_episode
from lerobot_safernav import schema
from lerobot_safernav.deploy import replay as replay_cli
from lerobot_safernav.deploy.navigation import Topomap
from lerobot_safernav.deploy.navigator import Navigator, policy_model
from lerobot_safernav.deploy.preprocess import stored_observation
from lerobot_safernav.deploy.ros2_node import NodeParameters, build_navigator, on_camera_message
from lerobot_safernav.image_ops import center_crop_to_aspect
from lerobot_safernav.testing.random_policy import random_policy

CAMERA_HW = (120, 200)  # 16:10: cropped to 160x120, then resized to the stored 128x96


def camera_frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)  # structure at several scales
    smooth = np.asarray(Image.fromarray(coarse).resize(CAMERA_HW[::-1], Image.Resampling.BILINEAR))
    noise = rng.integers(-20, 21, (*CAMERA_HW, 3))
    return np.clip(smooth.astype(int) + noise, 0, 255).astype(np.uint8)


def camera_mask() -> np.ndarray:
    mask = np.zeros(CAMERA_HW, dtype=bool)
    mask[50:] = True
    mask[85:, 60:110] = False  # an obstacle on the floor
    return mask


class EncoderInputs:
    """The first input of each image encoder's stem (RGB, goal fusion, masks) during a call: the
    network inputs, after every preprocessing step. Row -1 of the frame batches is the live frame;
    row 0 of the goal batch the first candidate."""

    def __init__(self, model: torch.nn.Module):
        self.stems = {}
        for name, module in model.named_modules():
            for stem in ("._conv_stem", ".features.0.0"):  # EfficientNet-B0's, torchvision MobileNets'
                encoder = name.removesuffix(stem)
                if encoder != name and encoder.endswith(
                    ("obs_encoder", "goal_encoder", "seg_branch.encoder")
                ):
                    self.stems[encoder] = module
        assert self.stems, "no image encoder found"

    def record(self, run) -> dict[str, torch.Tensor]:
        seen: dict[str, torch.Tensor] = {}
        handles = [
            stem.register_forward_pre_hook(
                lambda _m, args, name=name: seen.setdefault(name, args[0].detach().clone())
            )
            for name, stem in self.stems.items()
        ]
        try:
            run()
        finally:
            for handle in handles:
                handle.remove()
        assert set(seen) == set(self.stems), f"encoders not run: {set(self.stems) - set(seen)}"
        return {name: x[0] if name.endswith("goal_encoder") else x[-1] for name, x in seen.items()}


class GivenMask:
    """Conversion's segmenter stand-in: the camera frame's mask, cropped like the frame."""

    def __init__(self, mask):
        self.mask = mask

    def traversable_masks(self, images, keys=None):
        return [center_crop_to_aspect(self.mask)] * len(images)


def training_row(frame: np.ndarray, mask: np.ndarray | None) -> dict[str, torch.Tensor]:
    """The frame through dataset conversion, as LeRobot's dataset serves the stored row (PNG is
    lossless, so the PNG round trip is left out; ``ToTensor`` is LeRobot's decoding)."""
    raw = SimpleNamespace(
        name="camera",
        num_frames=1,
        read_frame=lambda i: frame,
        mask_keys=["0"],
        frame_files=["0.png"],
        positions=np.zeros((1, 2)),
        yaws=np.zeros(1),
        source_file="camera",
        timestamps_s=None,
    )
    stored = process_episode(
        raw, GivenMask(mask if mask is not None else np.ones(CAMERA_HW, bool)), FrameOptions()
    )
    row = {schema.IMAGE_KEY: ToTensor()(Image.fromarray(stored.rgb[0]))}
    if mask is not None:
        row[schema.MASK_KEY] = ToTensor()(Image.fromarray(schema.mask_to_image(stored.traversable[0])))
    return row


def write_png(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)


@pytest.mark.parametrize("kind", ["vint", "safernav", "nomad", "gnm"])
def test_a_camera_frame_reaches_the_network_bit_identically_by_every_entry_point(kind, tmp_path, monkeypatch):
    from lerobot.policies.factory import make_pre_post_processors

    policy = random_policy(kind, seed=0)
    frame, goal, other_node = camera_frame(1), camera_frame(2), camera_frame(3)
    mask = camera_mask() if policy.config.uses_masks else None
    recorder = EncoderInputs(policy_model(policy))
    preprocessor, _ = make_pre_post_processors(policy.config)
    runs = {}

    def select_action(batch):
        policy.reset()
        policy.select_action(preprocessor(batch))

    row = training_row(frame, mask)
    row[schema.GOAL_IMAGE_KEY] = training_row(goal, None)[schema.IMAGE_KEY]
    runs["training data -> select_action"] = recorder.record(lambda: select_action(row))
    live = {
        **stored_observation(frame, mask, stored_size=policy.config.stored_frame_size),
        **stored_observation(goal, stored_size=policy.config.stored_frame_size, key=schema.GOAL_IMAGE_KEY),
    }
    runs["live frame -> select_action"] = recorder.record(lambda: select_action(live))

    topomap = Topomap([goal, other_node])
    navigator = Navigator(policy, topomap)
    runs["Navigator.step"] = recorder.record(lambda: navigator.step(frame, 0.0, mask=mask))

    # safernav-replay and the ROS 2 node read the policy, the frames, the topomap and the masks from disk
    monkeypatch.setattr(replay_cli, "load_policy", lambda path: policy)
    write_png(tmp_path / "frames" / "0.png", frame)
    for i, node in enumerate((goal, other_node)):
        write_png(tmp_path / "topomap" / f"{i}.png", node)
    segmenter = []
    if mask is not None:
        write_png(tmp_path / "masks" / "0.png", mask.astype(np.uint8) * 255)
        segmenter = ["--segmenter", f"masks:{tmp_path / 'masks'}"]
    argv = ["--policy", "ckpt", "--frames", str(tmp_path / "frames"), "--topomap", str(tmp_path / "topomap")]
    argv += ["--out", str(tmp_path / "replay"), *segmenter]
    runs["safernav-replay"] = recorder.record(lambda: replay_cli.main(argv))

    params = NodeParameters(
        policy_path="ckpt",
        topomap_dir=str(tmp_path / "topomap"),
        segmenter=f"masks:{tmp_path / 'masks'}" if mask is not None else "",
    )
    node_navigator = build_navigator(params)
    message = raw_msg(np.ascontiguousarray(frame[..., ::-1]), "bgr8", pad=2)
    runs["ROS 2 node"] = recorder.record(lambda: on_camera_message(node_navigator, message, 0.0))

    reference = runs.pop("training data -> select_action")
    height, width = policy.config.image_height, policy.config.image_width
    assert {x.shape[-2:] for x in reference.values()} == {(height, width)}
    assert reference[next(n for n in reference if n.endswith("obs_encoder"))].std() > 0.5  # not vacuous
    for entry, inputs in runs.items():
        for encoder, expected in reference.items():
            assert torch.equal(inputs[encoder], expected), f"{entry}: {encoder} input differs from training's"


def test_a_policy_records_its_datasets_stored_size_and_deployment_resizes_to_it():
    """Built on a dataset, a policy records the dataset's stored frame size; deployment makes camera
    frames into frames of that size (a policy trained on 85x64-stored frames: the processor's resize
    is then a no-op), else into the writers' default 128x96."""
    from lerobot_safernav.policies.vint.modeling_vint import ViNTPolicy

    inputs, outputs = schema.policy_features()
    config = ViNTPolicy.config_class(input_features=inputs, output_features=outputs, device="cpu")
    meta = SimpleNamespace(features=schema.dataset_features(64, 85, 0.255, None), repo_id="user/data", fps=4)
    policy = ViNTPolicy(config, dataset_meta=meta).eval()
    assert policy.config.stored_image_size == [64, 85] and policy.config.stored_frame_size == (64, 85)
    assert random_policy("vint", seed=0).config.stored_frame_size == schema.DEFAULT_STORED_SIZE
    frame = camera_frame(4)
    navigator = Navigator(policy, Topomap([frame]))
    stored = stored_observation(frame, stored_size=(64, 85))[schema.IMAGE_KEY]
    expected = navigator.preprocess.step.observation({schema.IMAGE_KEY: stored})[schema.IMAGE_KEY]
    assert torch.equal(navigator.preprocess.rgb_tensor(frame), expected)
    # no second resize: only the normalization
    assert torch.allclose(expected[0, 0] * 0.229 + 0.485, stored[0], atol=1e-6)
