"""``--env.type=safernav_corridor``: the corridor env as a LeRobot ``EnvConfig``.

    lerobot-eval --policy.path=<policy checkpoint> --env.type=safernav_corridor \
        --env.layout=te --env.robot=robomaster --eval.n_episodes=10 --eval.batch_size=1 --policy.device=cpu

Kept free of numpy-heavy imports (``lerobot_safernav/__init__.py`` imports it to register the
type). Importing this module also registers the gym id :data:`GYM_ID` with a string entry point, so
``gym.make`` imports the simulator (``sim/env.py``) only when an env is made. The registration lives
here, not only in ``sim/env.py``, because of ``--eval.batch_size>1 --eval.use_async_envs=true``: the
``AsyncVectorEnv`` (``context="forkserver"``) workers start from a fresh interpreter and unpickle the
env factory, :func:`make_corridor_env` of this module with this config; unpickling it imports this
module, which registers the id before the worker's ``gym.make`` looks it up (:attr:`package_name`,
LeRobot's import-if-unregistered hook, runs in the main process only).

**Per-episode metrics do not depend on the batch size.** ``lerobot-eval`` steps every sub-env of a
batch until the longest episode ends and keeps one step past each episode's end
(``eval_policy``'s mask runs to ``done_index + 1``). With LeRobot's default
``EnvConfig.create_envs`` (``SAME_STEP`` autoreset, no freeze) that extra step would be the first
step of a new episode, its reward (route progress) added to the finished one. :meth:`create_envs`
wraps every sub-env in LeRobot's ``FreezeAfterEpisodeEnd`` with ``NEXT_STEP`` autoreset, as LeRobot's
own multi-task benchmarks build theirs: a finished sub-env replays its terminal transition with
reward 0 until ``rollout`` resets it for the next batch, so ``eval_info.json`` holds, per episode,
what a batch of one gives. What ``lerobot-eval`` reports per episode: ``success`` = the goal reached (the
env's ``is_success``: the goal node claimed within 0.75 m of it), ``sum_reward`` = route progress
gained [m], ``max_reward`` = the largest progress of one step. LeRobot 0.6.1 reads no other
``info`` key (its per-episode record is ``sum_reward``, ``max_reward``, ``success``, ``seed``), so
collisions and path length, which the env puts in every step's ``info``, are the benchmark's
(``safernav-sim benchmark``).

LeRobot's ``preprocess_observation`` turns the env's ``pixels`` dict into
``observation.images.{image,mask,goal_image}`` and ``agent_pos`` into ``observation.state``;
:meth:`SaferNavCorridorEnvConfig.get_env_processors` renames the three images to the keys the
policies read (``observation.image``, ``observation.mask``, ``observation.goal_image``; ``nomad``
reads no mask). The subgoal image comes from the env's privileged localization (see
``sim/env.py``); ``safernav-sim benchmark`` runs ViNT's full protocol instead.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import freeze_after_episode_end
from lerobot.processor import PolicyProcessorPipeline, RenameObservationsProcessorStep

from lerobot_safernav import schema

ENV_TYPE = "safernav_corridor"
GYM_NAMESPACE = "lerobot_safernav"
GYM_TASK = "SaferNavCorridor-v0"
GYM_ID = f"{GYM_NAMESPACE}/{GYM_TASK}"
ENV_MODULE = "lerobot_safernav.sim.env"
ENTRY_POINT = f"{ENV_MODULE}:SaferNavCorridorEnv"
MAX_EPISODE_STEPS = 1500
# preprocess_observation's names -> the policies' names
IMAGE_RENAMES = {
    "observation.images.image": schema.IMAGE_KEY,
    "observation.images.mask": schema.MASK_KEY,
    "observation.images.goal_image": schema.GOAL_IMAGE_KEY,
}


def evaluated_policy_config():
    """The config of the policy ``lerobot-eval`` evaluates (``--policy.path``, with the command line's
    ``--policy.*`` overrides, as LeRobot's ``EvalPipelineConfig`` loads it), or None without a policy
    path. LeRobot builds the env before the policy and hands the env config nothing of it, so the env
    reads the same arguments LeRobot's eval config reads."""
    from lerobot.configs import parser

    path = parser.get_path_arg("policy")
    if not path:
        return None
    from lerobot.configs.policies import PreTrainedConfig

    overrides = parser.get_yaml_overrides("policy") + (parser.get_cli_overrides("policy") or [])
    return PreTrainedConfig.from_pretrained(path, cli_overrides=overrides)


def sim_frame_size(policy_config) -> tuple[int, int]:
    """(H, W) the simulator renders camera frames at for a policy: the size its training frames were
    stored at (``stored_image_size``), so the deployment resize and the processor turn a rendered frame
    into the pixels training saw; a policy that did not record it: its network input size; no policy:
    ``schema.DEFAULT_IMAGE_SIZE``."""
    if policy_config is None:
        return schema.DEFAULT_IMAGE_SIZE
    if policy_config.stored_image_size:
        return tuple(int(n) for n in policy_config.stored_image_size)
    return int(policy_config.image_height), int(policy_config.image_width)


def policy_driving(policy_config) -> dict:
    """metric_waypoint_spacing, waypoint_index, radius, close_threshold of ``policy_config`` (or the
    simulator's defaults for None), as ``deploy.navigation.driving_settings`` resolves them."""
    from lerobot_safernav.deploy.navigation import driving_settings
    from lerobot_safernav.sim.datagen import METRIC_WAYPOINT_SPACING  # the simulator expert's

    driving = driving_settings(policy_config)._asdict()
    spacing = getattr(policy_config, "metric_waypoint_spacing", None)
    return {"metric_waypoint_spacing": METRIC_WAYPOINT_SPACING if spacing is None else spacing, **driving}


def register_gym_env() -> None:
    """Register :data:`GYM_ID` once; cheap (the entry point is a string, nothing is imported)."""
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS)


register_gym_env()


def make_corridor_env(config: SaferNavCorridorEnvConfig) -> gym.Env:
    """One sub-env of :meth:`SaferNavCorridorEnvConfig.create_envs`: ``gym.make`` with the config's
    id and keyword arguments (module level, so a vector-env worker that unpickles it imports this
    module and with it the gym id)."""
    return gym.make(config.gym_id, disable_env_checker=config.disable_env_checker, **config.gym_kwargs)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class SaferNavCorridorEnvConfig(EnvConfig):
    """A TE / CY / random corridor trial (``sim/env.py``); the fields are the env's keyword arguments."""

    task: str | None = GYM_TASK
    fps: int = schema.DEFAULT_FPS
    episode_length: int = MAX_EPISODE_STEPS
    """Upper bound of steps per episode (TimeLimit); the env itself ends at 3 x the expert's time."""
    layout: str = "te"
    robot: str = "robomaster"
    obstacles: bool = True
    dynamic: str | None = None
    """``corner_appear`` or ``front_approach`` (CY, moving robot, no boxes)."""
    building_seed: int | None = None
    image_height: int | None = None
    """Rendered frame height; None: the evaluated policy's stored frame size (what the benchmark renders
    for it), ``schema.DEFAULT_IMAGE_SIZE`` without a policy path."""
    image_width: int | None = None
    topomap_every: int = 6
    goal_at_m: float | None = None
    """End the topomap at the first node this far along the route (short evaluations)."""
    stuck_seconds: float = 20.0
    metric_waypoint_spacing: float | None = None
    """Metres per step of the evaluated policy's data: the privileged localization counts route
    distances in these steps against the close threshold. None: the evaluated policy's (``--policy.path``)
    saved ``metric_waypoint_spacing``; 0.05, the simulator expert's, without a policy path."""
    waypoint_index: int | None = None
    """Predicted waypoint the PD controller steers to. None: the evaluated policy's saved
    ``waypoint_index`` (navigate.py's 2 without a policy path); the same for the two below."""
    radius: int | None = None
    close_threshold: float | None = None
    benchmark_seed: int | None = None
    """Set: episode seed k (``lerobot-eval --seed=s`` seeds its episodes s, s + 1, ...) runs trial k of
    ``safernav-sim benchmark --seed <benchmark_seed>`` in this layout: its obstacles and start pose.
    None: obstacles and start drawn from the episode seed."""
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.resolve_from_policy(evaluated_policy_config())
        image_shape = (self.image_height, self.image_width, 3)
        self.features = {
            schema.ACTION_KEY: PolicyFeature(
                type=FeatureType.ACTION, shape=(schema.HORIZON * schema.WAYPOINT_DIM,)
            ),
            "pixels/image": PolicyFeature(type=FeatureType.VISUAL, shape=image_shape),
            "pixels/mask": PolicyFeature(type=FeatureType.VISUAL, shape=image_shape),
            "pixels/goal_image": PolicyFeature(type=FeatureType.VISUAL, shape=image_shape),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(3,)),
        }
        self.features_map = {
            schema.ACTION_KEY: schema.ACTION_KEY,
            "pixels/image": schema.IMAGE_KEY,
            "pixels/mask": schema.MASK_KEY,
            "pixels/goal_image": schema.GOAL_IMAGE_KEY,
            "agent_pos": "observation.state",
        }

    def resolve_from_policy(self, policy_config) -> None:
        """Fill the fields left None from the evaluated policy's config (what its checkpoint saved, with
        any ``--policy.*`` override), so the env drives it as the benchmark does; refuse a policy whose
        context the env's step rate would break."""
        height, width = sim_frame_size(policy_config)
        resolved = {**policy_driving(policy_config), "image_height": height, "image_width": width}
        for name, value in resolved.items():
            if getattr(self, name) is None:
                setattr(self, name, value)
        if policy_config is None:
            return
        rate = policy_config.inference_rate_hz or policy_config.fps
        if abs(float(rate) - float(self.fps)) > 1e-6:
            raise ValueError(
                f"the policy expects select_action at {rate:g} Hz (fps={policy_config.fps:g}, "
                f"inference_rate_hz={policy_config.inference_rate_hz}) but the env steps at {self.fps} Hz; "
                f"pass --policy.inference_rate_hz={self.fps} (its context keeps its own {policy_config.fps:g} Hz spacing)"
            )

    @property
    def package_name(self) -> str:
        """The module whose import registers :attr:`gym_id` (this one; LeRobot imports it if the id is missing)."""
        return __name__

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "layout": self.layout,
            "robot": self.robot,
            "obstacles": self.obstacles,
            "dynamic": self.dynamic,
            "building_seed": self.building_seed,
            "image_height": self.image_height,
            "image_width": self.image_width,
            "topomap_every": self.topomap_every,
            "goal_at_m": self.goal_at_m,
            "stuck_seconds": self.stuck_seconds,
            "metric_waypoint_spacing": self.metric_waypoint_spacing,
            "waypoint_index": self.waypoint_index,
            "radius": self.radius,
            "close_threshold": self.close_threshold,
            "benchmark_seed": self.benchmark_seed,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
        }

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{type: {0: vector env}}`` of ``n_envs`` corridor envs, each frozen after its episode
        ends (LeRobot's ``freeze_after_episode_end``, ``NEXT_STEP`` autoreset); async (forkserver
        workers) when ``use_async_envs`` and ``n_envs > 1``."""
        factories = [
            freeze_after_episode_end(functools.partial(make_corridor_env, self)) for _ in range(n_envs)
        ]
        autoreset = gym.vector.AutoresetMode.NEXT_STEP
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(factories, context="forkserver", autoreset_mode=autoreset)
        else:
            vec = gym.vector.SyncVectorEnv(factories, autoreset_mode=autoreset)
        return {self.type: {0: vec}}

    def get_env_processors(self):
        pre = PolicyProcessorPipeline(steps=[RenameObservationsProcessorStep(rename_map=dict(IMAGE_RENAMES))])
        return pre, PolicyProcessorPipeline(steps=[])
