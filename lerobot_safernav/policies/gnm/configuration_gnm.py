"""Configuration of the ``gnm`` policy: GNM (Shah et al., "GNM: A General Navigation Model to Drive
Any Robot", ICRA 2023), ViNT's predecessor in the authors' own code (``vint_train/models/gnm``).

GNM fuses before it encodes: the context frames are stacked on channels into one observation
encoder, and the context with the goal into one goal encoder; two ReLU projections, a 256 -> 32 MLP
and ViNT's linear heads follow. It shares the data path, the loss and the optimization with ``vint``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from lerobot.configs import PreTrainedConfig

from lerobot_safernav import schema
from lerobot_safernav.policies.configuration_navigation import BatchNormMixin, NavigationConfigMixin
from lerobot_safernav.policies.vint.configuration_vint import ViNTDecoderMixin, ViNTTrainingMixin


@PreTrainedConfig.register_subclass("gnm")
@dataclass
class GNMConfig(ViNTTrainingMixin, BatchNormMixin, NavigationConfigMixin, PreTrainedConfig):
    """GNM: MobileNetV2 over the P + 1 stacked context frames and over context + goal (3 (P + 2)
    channels), each projected to 1024 with a ReLU, then 2048 -> 256 -> 32 with ReLUs, a linear distance
    head and a linear action head (GNM's model, ``obs_encoding_size`` / ``goal_encoding_size`` 1024)."""

    # Configs written before ViNT's transformer settings moved to ``ViNTDecoderMixin`` hold them.
    obsolete_fields = tuple(f.name for f in fields(ViNTDecoderMixin))

    image_encoder: str | None = None
    """GNM's encoder, torchvision's MobileNetV2 with a stem for the stacked frames; ``conv4`` is the
    lighter option for training on a CPU (``results/training/README.md``). Not given: the
    initial checkpoint's, else ``mobilenet-v2``."""
    SETTING_DEFAULTS: ClassVar[dict[str, Any]] = {
        **NavigationConfigMixin.SETTING_DEFAULTS,
        "image_encoder": "mobilenet-v2",
    }
    obs_encoding_size: int = 1024
    """Width of the observation encoding (GNM's obs_encoding_size)."""
    goal_encoding_size: int = 1024
    """Width of the goal encoding (GNM's goal_encoding_size)."""
    latent_layers: list[int] = field(default_factory=lambda: [256, 32])
    """The MLP from the concatenated encodings to z, ReLU after each: [256, 32] (GNM's linear_layers)."""
    gnm_checkpoint: str | None = None
    """Initialize from a ``gnm`` checkpoint of this package (folder or Hub repo id); strict: every tensor
    must match. The released gnm_large.pth is not imported."""
    encoder_dropout: float = 0.0
    """GNM applies no dropout to its encodings."""

    def validate_features(self) -> None:
        self.validate_vint_features()
        self.input_features.pop(schema.MASK_KEY, None)  # GNM reads no masks
