"""A stand-in ``vint`` policy for the Navigator whose distances are image differences, so topomap
localization can be tested without a trained network (the simulator runner, the topomap replay)."""

from types import SimpleNamespace

import torch
from torch import nn

from lerobot_safernav import schema
from lerobot_safernav.policies.modeling_navigation import NavigationOutput, NavigationPolicy


class ImageMatchModel(nn.Module):
    """A ``NavigationModel`` with an image-difference 'distance': how far a goal image is from the live
    frame, by mean squared difference of the normalized pixels; waypoints straight ahead."""

    uses_masks = False

    def __init__(self, scale: float):
        super().__init__()
        self.scale = nn.Parameter(
            torch.tensor(scale), requires_grad=False
        )  # (the Navigator reads device/dtype off it)

    def encode_observations(self, rgb):
        return rgb.flatten(1)[:, :4]

    def encode_goals(self, current, goals):
        return ((current - goals) ** 2).mean(dim=(1, 2, 3))[:, None]

    def decode(self, obs_tokens, goal_tokens):
        return goal_tokens

    def encode_masks(self, masks):
        raise TypeError("no masks")

    refine_masks = encode_masks

    def heads(self, z, seg_tokens=None):
        straight = torch.zeros(z.shape[0], 5, 4)
        straight[:, :, 0] = torch.arange(1, 6, dtype=torch.float32)  # 1 step per waypoint, straight ahead
        straight[:, :, 2] = 1.0
        return NavigationOutput(distance=z * self.scale, action=straight)


class ImageMatchPolicy(nn.Module):
    """A stand-in ``vint`` policy for the Navigator: distances from image similarity, waypoints ahead."""

    name = "vint"

    def __init__(self, scale: float):
        super().__init__()
        self.model = ImageMatchModel(scale)
        self.config = SimpleNamespace(
            context_size=5,
            fps=4,
            metric_waypoint_spacing=0.05,
            image_height=64,
            image_width=85,
            device="cpu",
            uses_masks=False,
            inference_rate_hz=None,
            stored_frame_size=schema.DEFAULT_STORED_SIZE,
        )

    # the Navigator drives a policy's inference state and blending: the base's, which need only the config
    new_inference_state = NavigationPolicy.new_inference_state
    blend = NavigationPolicy.blend
    blend_weight = NavigationPolicy.blend_weight

    def reset(self):
        pass


def calibrated_scale(topomap, frames_between_nodes: float = 6.0) -> float:
    """Image difference -> frames: consecutive nodes count as ``frames_between_nodes``."""
    from lerobot_safernav.deploy.preprocess import FramePreprocessor

    goals = FramePreprocessor(ImageMatchPolicy(1.0).config).goal_tensors(topomap.images)
    steps = ((goals[1:] - goals[:-1]) ** 2).mean(dim=(1, 2, 3))
    return float(frames_between_nodes / steps.median())
