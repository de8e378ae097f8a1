"""GNM as a LeRobot policy (``configuration_gnm``): a second from-scratch baseline beside ViNT, and
the one whose early fusion learns the waypoints when trained from scratch on a CPU
(``results/training/README.md``).

The network is the shared ``GNMBackbone`` (``networks/gnm_backbone.py``: its tokens are the pixels,
so one inference path serves it: the policy's ``select_action``, the deployment ``Navigator`` and the
simulator run GNM exactly as they run ViNT) plus ViNT's linear heads.
"""

from __future__ import annotations

from torch import Tensor

from lerobot_safernav.networks.gnm_backbone import GNMBackbone
from lerobot_safernav.policies.gnm.configuration_gnm import GNMConfig
from lerobot_safernav.policies.modeling_navigation import NavigationOutput
from lerobot_safernav.policies.policy_common import TrainingInputs
from lerobot_safernav.policies.vint.modeling_vint import ViNTHeads, ViNTPolicy


class GNMModel(ViNTHeads, GNMBackbone):
    """GNM on normalized inputs: (B, P+1, 3, H, W) context and (B, 3, H, W) goal -> distance (B, 1),
    waypoints (B, H, 4) and z (B, 32). The backbone's modules sit at the top level, as GNM names them."""

    network_name = "GNM"

    def __init__(self, config: GNMConfig):
        super().__init__(
            config, config.obs_encoding_size, config.goal_encoding_size, list(config.latent_layers)
        )
        self.context_size = config.context_size
        self.build_heads(self.latent_dim, config.len_traj_pred)

    # ----- NavigationModel -----
    def encode_observations(self, frames: Tensor) -> Tensor:
        return self.encode_frames(frames)

    def forward(self, context: Tensor, goal: Tensor, masks: Tensor | None = None) -> NavigationOutput:
        return self.heads(GNMBackbone.forward(self, context, goal))


class GNMPolicy(ViNTPolicy):
    """GNM trained with ViNT's loss and goal sampling on the package's datasets (masks are ignored)."""

    config_class = GNMConfig
    name = "gnm"
    method_summary = "GNM (ViNT's early-fusion predecessor)"

    def make_model(self, config: GNMConfig) -> GNMModel:
        return GNMModel(config)

    def load_initial_checkpoint(self, source: str) -> None:
        from lerobot_safernav.checkpoints.vint_import import start_from_policy_checkpoint

        start_from_policy_checkpoint(self.model, self.config, source, "gnm")

    def loss_terms(self, out: NavigationOutput, inputs: TrainingInputs) -> dict[str, Tensor]:
        """ViNT's loss (``ViNTPolicy.loss_terms``), with which GNM's own code trains it too."""
        return super().loss_terms(out, inputs)
