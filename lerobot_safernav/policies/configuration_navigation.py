"""Settings every navigation policy of the package shares: the image encoders, the data path (goal
windows, spacing, rate), the inference context, and the optimizer/scheduler presets; the mixins of the
network settings several types share (``TokenTransformerMixin``, ``BatchNormMixin``); and
:func:`load_policy_config`, which reads a config an older version of a type wrote.

Every policy type (``safernav``, ``vint``, ``nomad``, ``gnm``, later ones) is ``NavigationConfigMixin``
+ ``PreTrainedConfig`` + the mixins of the settings its network reads + its own fields, among them the
one field that names its initial checkpoint (``policies/registry.py``); nothing here is specific to
one of them.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from huggingface_hub import hf_hub_download
from huggingface_hub.constants import CONFIG_NAME
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import PipelineFeatureType
from lerobot.optim import AdamWConfig
from lerobot.optim.schedulers import CosineAnnealingWithWarmupSchedulerConfig, LRSchedulerConfig

from lerobot_safernav import schema
from lerobot_safernav.networks.encoder_names import IMAGE_ENCODERS
from lerobot_safernav.policies import driving
from lerobot_safernav.policies.goal_sampling import action_offsets
from lerobot_safernav.policies.processor_navigation import NavigationObservationProcessorStep

logger = logging.getLogger(__name__)
HUB_DOWNLOAD_ARGS = ("force_download", "proxies", "token", "cache_dir", "local_files_only", "revision")


@LRSchedulerConfig.register_subclass("cosine_annealing_over_horizon")
@dataclass
class CosineAnnealingOverHorizonSchedulerConfig(LRSchedulerConfig):
    """Linear warm-up, then cosine annealing from the peak to zero over ``num_decay_steps``, whatever
    ``--steps`` is: a run stopped before its horizon keeps the learning rate it had there.

    Written here because LeRobot's two cosines cannot express it: ``cosine_annealing_with_warmup``
    always anneals over ``--steps``, and ``cosine_decay_with_warmup`` rescales its decay to ``--steps``
    when the run is shorter.
    """

    num_warmup_steps: int
    num_decay_steps: int

    def build(self, optimizer, num_training_steps: int):
        from torch.optim.lr_scheduler import LambdaLR

        def lr_lambda(step: int) -> float:
            if step < self.num_warmup_steps:
                return step / max(1, self.num_warmup_steps)
            progress = (step - self.num_warmup_steps) / max(1, self.num_decay_steps - self.num_warmup_steps)
            return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))

        return LambdaLR(optimizer, lr_lambda, -1)


@dataclass
class TokenTransformerMixin:
    """The transformer over a context's observation tokens and the goal token: ViNT's f (``vint``,
    ``safernav``) and NoMaD's goal-masking transformer (``nomad``), under the names of both released
    configs. GNM has none."""

    mha_num_attention_heads: int = 4
    """Attention heads of the RGB transformer f: 4 (§4.2 Decoder; released vint.yaml). Changes no tensor
    shape, so a wrong value loads silently: the ViNT importer records the value it assumes."""
    mha_num_attention_layers: int = 4
    """Layers of the RGB transformer f: 4 (§4.2; released vint.yaml)."""
    mha_ff_dim_factor: int = 4
    """Feed-forward width of f as a multiple of the token size (released vint.yaml)."""
    mha_dropout: float = 0.1
    """Dropout inside f: PyTorch's default, which ViNT's MultiLayerDecoder leaves in place."""


@dataclass
class BatchNormMixin:
    """The setting of encoders with BatchNorms (``vint``, ``gnm``, ``safernav``; NoMaD's have GroupNorms)."""

    batch_norm_momentum: float = 0.01
    """PyTorch momentum of the EfficientNet BatchNorms: 0.01, efficientnet_pytorch's (TF's 0.99), as
    ViNT trained. The running statistics then average over ~100 steps, so a run of a few hundred steps
    from scratch evaluates with statistics of weights it has left behind (outputs that barely depend on
    the input); short runs can use PyTorch's 0.1. Not stored in checkpoints (no tensor)."""


@dataclass
class NavigationConfigMixin:
    """The settings every navigation policy shares: the image encoders (each type overrides the
    defaults it changes), the data path, the inference context and the presets. The network settings
    only some types have are in ``TokenTransformerMixin``, ``BatchNormMixin`` and ViNT's
    ``ViNTDecoderMixin``; fields a type's older versions saved and it never used are its
    ``obsolete_fields``, dropped when such a config is loaded (:func:`load_policy_config`).

    To start from released weights they must equal the checkpoint's (ViNT's `train/config/vint.yaml`,
    NoMaD's `nomad.yaml`); the importers check those they can read from tensor shapes.
    """

    obsolete_fields: ClassVar[tuple[str, ...]] = ()
    """Keys of ``config.json`` files that name settings the type does not use (ViNT's transformer in a
    GNM config, say): dropped with a notice when such a file is loaded."""

    scheduler_decay_steps: int | None = None
    """Steps the cosine anneals over after the warm-up; None: the run's ``--steps`` (LeRobot's
    ``cosine_annealing_with_warmup``). Larger than ``--steps``, the run stops at the learning rate the
    longer schedule has there (``CosineAnnealingOverHorizonSchedulerConfig``)."""
    context_size: int | None = None
    """P: past frames besides the current one; 6 RGB frames o_{t-P:t} (§4.1 Input Representation).
    Not given: the initial checkpoint's, else 5 (``SETTING_DEFAULTS``)."""
    image_width: int | None = None
    """Input width W: frames are 85x64 (W x H) (§4.1). Not given: the initial checkpoint's, else 85."""
    image_height: int | None = None
    """Input height H (§4.1). Not given: the initial checkpoint's, else 64."""
    len_traj_pred: int = schema.HORIZON
    """H: waypoints predicted, each (dx, dy, cos theta, sin theta) (§3, eq. 2). The heading is stored
    cos-first as in ViNT's code so the released action head applies unchanged."""
    image_encoder: str | None = None
    """The CNN of every image encoder (psi, phi; SAFER-Nav's segmentation encoder): EfficientNet-B0, ViNT's
    and the paper's (§4.2), or ``mobilenet-v3-small`` (torchvision's, random init), a lighter option for
    training from scratch on a CPU; the released ViNT and NoMaD weights are EfficientNet-B0 only. Not
    given: the initial checkpoint's, else EfficientNet-B0."""
    obs_encoding_size: int = 512
    """Token size of the observation and goal-fusion encoders, psi(o_i), phi(o_t, o_s) in R^512 (§4.2)."""
    encoder_dropout: float = 0.2
    """Dropout on the pooled EfficientNet feature, as ViNT's encoders apply it (efficientnet-b0 default)."""

    # Data path (ViNT_Dataset, train/config/vint.yaml): see lerobot_safernav/policies/goal_sampling.py.
    max_goal_distance: int = 20
    """Goals are drawn 0..20 steps ahead (ViNT distance.max_dist_cat); offset 0 means a negative goal
    from another trajectory, labelled with this maximum distance."""
    max_goal_behind: int = 0
    """Also draw goals up to this many frames *behind* the current one (context frames), labelled with
    how far behind they are and given no action loss (``goal_sampling``). ViNT's localization compares the
    nodes on both sides of the robot but its data labels only goals ahead, so the nodes just behind it are
    read by extrapolation. 0 (the default) is ViNT's sampling; at most ``context_size``. In the simulator's G2
    (``results/sim_study/gates/retrains``) goals behind make those distances truer and the localization worse:
    the nodes behind then read as close as the robot's own, so it trails the robot."""
    distance_at_episode_ends: bool = False
    """Train the distance head also on contexts in each episode's last ``len_traj_pred`` frames (no
    action label there, so no action loss), and let LeRobot's sampler start windows there. ViNT indexes
    only contexts with a full action horizon, so an episode's last frame, where a topomap's goal image
    is taken, is never a goal closer than 5 steps (``goal_sampling``). False: ViNT's set."""
    min_action_distance: int = 0
    """The action loss applies to positive goals with min < distance < max (ViNT action.min_dist_cat)."""
    max_action_distance: int = 10
    """Upper bound of that range (ViNT action.max_dist_cat)."""
    metric_waypoint_spacing: float | None = None
    """Metres per step of the training data: waypoint labels are divided by it, as ViNT's
    ``normalize: True`` does, and outputs are multiplied back, so actions are metric outside the
    network. Not given: the training dataset's (datasets record theirs), else 0.255 m, HuRoN/SACSoN's
    (ViNT data_config.yaml); a given value that differs from the dataset's is refused."""
    contexts_per_window: int = 1
    """Contexts drawn from each loaded window (pair expansion, ``goal_sampling``): C current frames
    ``context_stride`` apart, which share their observation frames, so the encoder passes per pair fall
    from P + 2 to 1 + (P + (C - 1) s + 1) / (C G). 1 is ViNT's sampling (one context per sample)."""
    goals_per_context: int = 1
    """Goals drawn by ViNT's rule for each context (G); each is a (context, goal) pair of the loss."""
    context_stride: int = 1
    """Frames between the current frames of a window's contexts (s)."""
    train_on_episode_starts: bool = False
    """Also train on each episode's first P frames, whose context LeRobot pads by repeating the
    episode's first frame, which is what a deployed context holds at start-up (the first frame fills
    it). ViNT's dataset skips them (False, the default); a policy whose context spans seconds (1 Hz
    data) otherwise starts every run on contexts it never saw."""
    fps: float | None = None
    """Frame rate of the training data. At inference the context buffer keeps frames 1/fps apart. Not
    given: the training dataset's, else 4 Hz (ViNT's processing); a given value that differs from the
    dataset's is refused."""
    inference_rate_hz: float | None = None
    """Rate at which ``select_action`` is called, a whole multiple r of ``fps``: the context takes every
    r-th call's frame, so the history is spaced as in training. None: same as ``fps``."""
    stored_image_size: list[int] | None = None
    """(H, W) of the training dataset's stored frames, recorded when the policy is built on a dataset.
    A camera frame at deployment is made into such a frame as dataset conversion makes them (4:3 crop,
    PIL resize), then goes through the processor's resize to the input size, as training frames did.
    None (a policy not built on a dataset): the writers' default, ``schema.DEFAULT_STORED_SIZE``."""

    # How the policy is driven (ViNT's navigate.py), saved with the checkpoint: lerobot-eval's env, the
    # benchmark, the Navigator, safernav-replay and the ROS 2 node read them (a flag given there wins).
    # Not given: the initial checkpoint's (a fine-tune is driven as its backbone was tuned), else
    # navigate.py's (``SETTING_DEFAULTS``); a given value wins over the checkpoint's.
    waypoint_index: int | None = None
    """Predicted waypoint (0-based) the PD controller steers to: 2, navigate.py's default. Its distance
    ahead scales with the data's metres per step, so a policy trained on sparser frames (e.g. 1 Hz,
    0.2 m per step) can need a nearer one; set it to the waypoint the policy was tuned on."""
    localization_radius: int | None = None
    """Topomap nodes scored on each side of the current localization (navigate.py ``--radius``: 4)."""
    close_threshold: float | None = None
    """Predicted temporal distance (steps) under which a node counts as reached (navigate.py
    ``--close-threshold``: 3)."""

    cpu_threads: int | None = None
    """Torch CPU threads when the policy runs on the CPU. None: the usable CPUs minus the 1-minute load
    average (others' busy cores), unless OMP_NUM_THREADS is set (``policy_common.cpu_threads_for``):
    torch's threads meet at every parallel op, so one on a core another process holds stalls the step."""
    channels_last: bool = True
    """Run the EfficientNet-B0 encoders channels-last (NHWC), which oneDNN (CPU) and cuDNN (GPU) run
    faster (``bench/bench_train.py``); outputs equal the NCHW ones to float rounding (~1e-6). Saved
    weights are the same either way."""

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )
    """LeRobot's normalizer is not used: RGB gets ViNT's fixed ImageNet mean/std and masks stay binary
    (``processor_navigation``); waypoints are scaled by ``metric_waypoint_spacing`` inside the policy."""

    initialized_from: str | None = None
    """Written by the ViNT importer: the checkpoint the backbone came from and the settings it assumed
    (the head count cannot be read from tensors). Provenance only; nothing is loaded from it."""

    # The fields above that default to None are read from what the policy is built on: the initial
    # checkpoint (``CHECKPOINT_SETTINGS``, in ``__post_init__``, since the dataset's frame windows
    # already depend on the context size) or the training dataset (``DATASET_SETTINGS``, when the
    # policy is built on its metadata: ``policy_common.apply_dataset_settings``). Where neither
    # records one, these values are used; a saved config holds the values resolved.
    CHECKPOINT_SETTINGS: ClassVar[tuple[str, ...]] = (
        "image_encoder",
        "context_size",
        "image_width",
        "image_height",
    )
    DATASET_SETTINGS: ClassVar[tuple[str, ...]] = ("fps", "metric_waypoint_spacing")
    # How the initial checkpoint is driven carries over too, but a given value is a choice, not a conflict.
    DRIVING_SETTINGS: ClassVar[tuple[str, ...]] = (
        "waypoint_index",
        "localization_radius",
        "close_threshold",
        "inference_rate_hz",
    )
    SETTING_DEFAULTS: ClassVar[dict[str, Any]] = {
        "waypoint_index": driving.DEFAULT_WAYPOINT_INDEX,
        "localization_radius": driving.DEFAULT_RADIUS,
        "close_threshold": driving.DEFAULT_CLOSE_THRESHOLD,
        "image_encoder": "efficientnet-b0",
        "context_size": 5,
        "image_width": schema.DEFAULT_IMAGE_SIZE[1],
        "image_height": schema.DEFAULT_IMAGE_SIZE[0],
        "fps": float(schema.DEFAULT_FPS),
        "metric_waypoint_spacing": 0.255,
    }

    def __post_init__(self) -> None:
        super().__post_init__()
        # Neither is a dataclass field, so neither is saved: the given values that differ from the
        # initial checkpoint's (refused by validate_settings: draccus would replace a ValueError
        # raised here by "Couldn't instantiate class"), and the dataset settings left to the dataset.
        self.checkpoint_conflicts = self.settings_from_checkpoint()
        self.unset_dataset_settings = {name for name in self.DATASET_SETTINGS if getattr(self, name) is None}
        for name, value in self.SETTING_DEFAULTS.items():
            if getattr(self, name) is None:
                setattr(self, name, value)

    def settings_from_checkpoint(self) -> list[str]:
        """Fill the ``CHECKPOINT_SETTINGS`` left at None from the initial checkpoint (the field the
        registry names for this type); returns a line for each given value that differs from the one
        it records, naming both and the flag."""
        # The registry binds each config class's initial-checkpoint field onto it (it imports every
        # config class, so a config cannot import it)
        field_name = getattr(type(self), "initial_checkpoint_field", None)
        source = getattr(self, field_name) if field_name else None
        if not source:
            return []
        from lerobot_safernav.checkpoints.sources import recorded_settings

        conflicts = []
        names = self.CHECKPOINT_SETTINGS + self.DRIVING_SETTINGS
        for name, recorded in recorded_settings(str(source), names).items():
            given = getattr(self, name)
            if given is None:
                setattr(self, name, recorded)
                logger.info("%s=%s from the initial checkpoint %s", name, recorded, source)
            elif given != recorded and name not in self.DRIVING_SETTINGS:
                conflicts.append(
                    f"--policy.{field_name}={source} records {name}={recorded} but "
                    f"--policy.{name}={given} was given; leave --policy.{name} out to take the checkpoint's"
                )
        return conflicts

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        """LeRobot's ``PreTrainedConfig.from_pretrained`` through :func:`load_policy_config`."""
        return load_policy_config(pretrained_name_or_path, **kwargs)

    @property
    def uses_masks(self) -> bool:
        """Whether this policy reads traversability masks: derived from its input features (as ACT
        branches on its image and state features), the one switch the runtime, the simulator and the
        tools ask."""
        return schema.MASK_KEY in self.input_features

    @property
    def stored_frame_size(self) -> tuple[int, int]:
        """(H, W) that deployment makes camera frames into before the processor: ``stored_image_size``."""
        size = self.stored_image_size or schema.DEFAULT_STORED_SIZE
        return int(size[0]), int(size[1])

    @property
    def drop_n_last_frames(self) -> int:
        """LeRobot's sampler skips the last H frames of each episode: they have no full 5-step horizon,
        and ViNT never samples them either (unless ``distance_at_episode_ends``)."""
        return 0 if self.distance_at_episode_ends else self.len_traj_pred

    @property
    def pairs_per_window(self) -> int:
        """(context, goal) pairs of the loss per loaded window: C * G."""
        return self.contexts_per_window * self.goals_per_context

    def window_delta_indices(self) -> list[int]:
        """Frames LeRobot loads per window: the first context (-P..0), the later contexts' current
        frames, then every context's goal candidates, up to (C - 1) s + 20."""
        last = (self.contexts_per_window - 1) * self.context_stride + self.max_goal_distance
        return list(range(-self.context_size, last + 1))

    @property
    def observation_delta_indices(self) -> list[int]:
        return self.window_delta_indices()

    @property
    def action_delta_indices(self) -> list[int]:
        """The ``action`` frames of each context's current frame (each holds its next 5 waypoints),
        and those 5, 10, ... later when ``len_traj_pred`` > 5 (chained: ``policy_common.context_labels``)."""
        return action_offsets(self.len_traj_pred, self.contexts_per_window, self.context_stride)

    def validate_settings(self) -> None:
        """Refuse a given setting that differs from the initial checkpoint's, an unknown image encoder,
        a pair layout below one, or a decay that ends in the warm-up."""
        if self.checkpoint_conflicts:
            raise ValueError(self.checkpoint_conflicts[0])
        if self.image_encoder not in IMAGE_ENCODERS:
            raise ValueError(f"image_encoder must be one of {IMAGE_ENCODERS}, got {self.image_encoder!r}")
        for name in ("contexts_per_window", "goals_per_context", "context_stride"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0 <= int(self.waypoint_index) < self.len_traj_pred:
            raise ValueError(
                f"waypoint_index must be within 0..len_traj_pred - 1 ({self.len_traj_pred - 1}), got {self.waypoint_index}"
            )
        if not 0 <= int(self.max_goal_behind) <= self.context_size:
            raise ValueError(
                f"max_goal_behind must be within 0..context_size ({self.context_size}), got {self.max_goal_behind}"
            )
        decay = self.scheduler_decay_steps
        if decay is not None and decay <= self.scheduler_warmup_steps:
            raise ValueError(
                f"scheduler_decay_steps ({decay}) must exceed scheduler_warmup_steps ({self.scheduler_warmup_steps})"
            )

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=tuple(self.optimizer_betas),
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> LRSchedulerConfig:
        if self.scheduler_decay_steps is None:
            return CosineAnnealingWithWarmupSchedulerConfig(num_warmup_steps=self.scheduler_warmup_steps)
        return CosineAnnealingOverHorizonSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps, num_decay_steps=self.scheduler_decay_steps
        )

    def validate_vint_features(self, label_waypoints: int | None = None) -> None:
        """Identity normalization, the RGB input, and an ``action`` output of ``label_waypoints``
        waypoints (default ``len_traj_pred``; a policy that chains longer labels passes the schema's)."""
        self.validate_normalization()
        if schema.IMAGE_KEY not in self.input_features:
            raise ValueError(
                f"{type(self).__name__} needs input feature '{schema.IMAGE_KEY}' (got {sorted(self.input_features)}); "
                "datasets must follow lerobot_safernav.schema"
            )
        # The saved features are the network's input, which the observation step resizes every frame
        # to (not the dataset's stored size, nor the 64x85 default of the features an import is built on).
        step = NavigationObservationProcessorStep(
            image_height=self.image_height, image_width=self.image_width
        )
        features = step.transform_features({PipelineFeatureType.OBSERVATION: dict(self.input_features)})
        self.input_features = features[PipelineFeatureType.OBSERVATION]
        action = self.output_features.get(schema.ACTION_KEY)
        expected = ((label_waypoints or self.len_traj_pred) * schema.WAYPOINT_DIM,)
        if action is None or tuple(action.shape) != expected:
            raise ValueError(
                f"{type(self).__name__} needs output feature '{schema.ACTION_KEY}' of shape {expected}, "
                f"got {None if action is None else tuple(action.shape)}"
            )

    def validate_normalization(self) -> None:
        not_identity = {
            k: str(v)
            for k, v in self.normalization_mapping.items()
            if NormalizationMode(v) is not NormalizationMode.IDENTITY
        }
        if not_identity:
            raise ValueError(
                f"normalization_mapping {not_identity} is not supported: RGB gets ImageNet's mean/std in the observation "
                "step, masks must stay binary and waypoints are scaled by metric_waypoint_spacing inside the policy; "
                "leave every entry IDENTITY"
            )


def load_policy_config(pretrained_name_or_path, **kwargs) -> PreTrainedConfig:
    """``PreTrainedConfig.from_pretrained`` (same arguments) for any type, reading a ``config.json`` that
    an older version of a navigation type wrote: the keys its config class lists in ``obsolete_fields``
    are dropped, with one notice line, before LeRobot parses it (draccus refuses a key a dataclass lacks).

    The package's loaders use it (``NavigationPolicy.from_pretrained``, each navigation config class's
    ``from_pretrained``); ``lerobot-train --policy.path`` and ``lerobot-eval --policy.path`` call
    LeRobot's own and so still refuse such a file."""
    source = str(pretrained_name_or_path)
    try:
        if Path(source).is_dir():
            config_file = Path(source) / CONFIG_NAME
        else:
            hub = {k: kwargs[k] for k in HUB_DOWNLOAD_ARGS if k in kwargs}
            config_file = Path(hf_hub_download(repo_id=source, filename=CONFIG_NAME, **hub))
        values = json.loads(config_file.read_text())
    except (OSError, ValueError):
        values = {}  # no readable config.json: LeRobot's loader says so in its own words
    config_class = PreTrainedConfig.get_known_choices().get(values.get("type"))
    obsolete = [k for k in getattr(config_class, "obsolete_fields", ()) if k in values]
    if not obsolete:
        return PreTrainedConfig.from_pretrained(pretrained_name_or_path, **kwargs)
    logger.warning(
        "%s: ignoring %s, saved by an older '%s' config that never used them",
        config_file,
        ", ".join(obsolete),
        values["type"],
    )
    with tempfile.TemporaryDirectory() as folder:
        current = {k: v for k, v in values.items() if k not in obsolete}
        (Path(folder) / CONFIG_NAME).write_text(json.dumps(current))
        return PreTrainedConfig.from_pretrained(folder, cli_overrides=kwargs.get("cli_overrides", []))
