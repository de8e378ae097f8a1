"""The sizes of a simulator study (``study.py``): :class:`StudyScale` and the two :data:`SCALES`,
``full`` (the result) and ``demo`` (the same path at toy size, a pipeline check)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav.deploy.navigation import DEFAULT_WAYPOINT_INDEX
from lerobot_safernav.sim.datagen import FPS, METRIC_WAYPOINT_SPACING
from lerobot_safernav.sim.env import TOPOMAP_EVERY


@dataclass(frozen=True)
class StudyScale:
    """Sizes of one study; ``full`` is the result, ``demo`` a pipeline check."""

    name: str
    free_runs: int  # expert runs (each gives ``phases`` episodes)
    box_runs: int
    corridor_length: tuple[float, float]
    backbone_steps: int
    safernav_steps: int
    # NoMaD trained in stage ``nomad`` as the backbone is (its data, encoder, pairs, optimizer and
    # schedule; NoMaD's own network, goal masking and EMA); 0: no NoMaD rows in the study
    nomad_steps: int = 0
    nomad_settings: tuple[tuple[str, object], ...] = ()
    # The policy type trained from scratch in stage ``backbone``, the one SAFER-Nav sits on and the
    # baseline of every comparison (with CARE on it): ``vint`` (the paper's) or ``gnm``.
    backbone: str = "vint"
    # ViNT's AdamW 5e-4 at its 256 pairs per step (16 windows x vint's 8 x 2 pairs); a study's
    # results.json records the scale, rates included, that it ran with.
    backbone_lr: float = 5e-4
    # pairs per loaded window (None: the policy type's defaults)
    contexts_per_window: int | None = None
    goals_per_context: int | None = None
    recovery_runs: int = 0  # recovery episodes added to data_free (``datagen``'s recovery_runs)
    end_recovery_runs: int = 0  # and recoveries into the goal (``datagen``'s end_recovery_runs)
    # the backbone's own settings over the study's run-of-hundreds-of-steps defaults (see _train):
    # a recovery episode's first frames are the veer, context only (train_on_episode_starts False)
    backbone_settings: tuple[tuple[str, object], ...] = ()
    # SAFER-Nav's settings over the paper's in every safernav stage (ablations included): its
    # segmentation encoder starts at random (a GNM backbone has no encoder to copy), and such an
    # encoder's cells need standardizing, and a frozen encoder, for the branch to leave the mean
    # predictor (results/training/diagnostics/seg_branch)
    safernav_settings: tuple[tuple[str, object], ...] = (
        ("seg_cell_batch_norm", True),
        ("freeze_seg_encoder", True),
    )
    max_turns: int = 2  # turns per randomized training corridor (``random_layout``)
    # the rate at which a fresh segmentation branch's transformer path leaves the mean predictor of the safe
    # target, where 1e-3 keeps it there
    # (results/training/diagnostics/seg_branch/seg_probe_cellbn_enc0_lr*.log)
    safernav_lr: float = 3e-4
    batch_size: int = 16
    frame_stride: int = 4
    phases: int | None = None  # phases of each expert run kept as episodes (None: all frame_stride)
    checkpoints: int = 4  # saved per training run (the learning curve's points)
    robots: tuple[str, ...] = ("robomaster", "turtlebot4", "locobot")
    # the robots whose cameras render the training data (``datagen``'s robots: run i as robot i mod n),
    # for data_free and data_boxes alike
    data_robots: tuple[str, ...] = ("robomaster",)
    envs: tuple[str, ...] = ("te", "cy")
    trials: int = 10  # per robot x env and per dynamic scenario (the paper's 10)
    dynamic: tuple[str, ...] = ("corner_appear", "front_approach")
    random_trials: int = 100
    random_methods: tuple[str, ...] | None = None  # None: SAFER-Nav and the backbone policy
    random_length: tuple[float, float] = (8.0, 16.0)
    # TE/CY benchmark and ablation: "policy" (ViNT's topomap localization by the policies' own distances)
    # or "privileged" (the subgoal from the true route position, as G1 and lerobot-eval)
    benchmark_localization: str = "policy"
    # a second benchmark run with privileged localization beside the primary one (``<out>/benchmark_privileged``);
    # only where the primary is the topomap's
    privileged_benchmark: bool = False
    # lerobot-train seeds of SAFER-Nav's fine-tune (stage ``safernav``: one run each, offset by the study's
    # --seed as every stage's seed is); the benchmark and random stages run SAFER-Nav once per seed on
    # the baselines' trials
    safernav_seeds: tuple[int, ...] = (1000,)
    # seeds of the ablation stages (``safernav_direct``, ``safernav_seg``, ``ablation``); None: the first of
    # ``safernav_seeds``
    ablation_seeds: tuple[int, ...] | None = None
    random_localization: str = (
        "privileged"  # 100 corridors x 5 methods: 2 encoder passes per step instead of ~11
    )
    gate_trials: int = 5  # per robot x env (TE, CY): the gates run on every robot of ``robots``
    # The camera-only setting (stages ``segmenter`` and ``depth``): the floor segmenter and the monocular
    # depth network, each distilled on data_boxes with this one budget, steps and batch alike (issue 39:
    # the same data budget); 0: no camera-only rows in the study
    distill_steps: int = 0
    distill_batch_size: int = 32
    # The CNN of every learned method's encoders alike (``image_encoder`` of every policy type): the
    # paper's EfficientNet-B0, or the lighter MobileNetV3-Small for training from scratch on a CPU.
    image_encoder: str = "efficientnet-b0"
    goal_at_m: float | None = None
    # 4 Hz frames between topomap nodes: ViNT's 1.5 s (create_topomap.py --dt 1 at rosbag play -r 1.5),
    # the env's TOPOMAP_EVERY, 0.3 m at 0.2 m/s; 1 m nodes (20) fail G1 where these pass it
    # (results/training/README.md, "The subgoal spacing")
    topomap_every: int = TOPOMAP_EVERY
    # The predicted waypoint ViNT's PD controller steers to in every closed-loop stage (gates,
    # benchmark, random, ablation) for every method: ViNT's navigate.py default 2
    waypoint_index: int = DEFAULT_WAYPOINT_INDEX
    # processes every closed-loop stage's episodes run in (``BenchmarkSettings.workers``; results alike)
    benchmark_workers: int = 1

    def __post_init__(self) -> None:
        if not self.safernav_seeds:
            raise ValueError(f"scale '{self.name}': safernav_seeds is empty; give at least one training seed")
        if self.privileged_benchmark and self.benchmark_localization != "policy":
            raise ValueError(
                f"scale '{self.name}': privileged_benchmark=True needs benchmark_localization='policy' "
                f"(the privileged run is the second table), got {self.benchmark_localization!r}"
            )
        stray = sorted(set(self.seeds_of_ablations) - set(self.safernav_seeds))
        if stray:
            raise ValueError(
                f"scale '{self.name}': ablation_seeds {stray} are not among safernav_seeds "
                f"{list(self.safernav_seeds)} (each ablation is compared with the full model at its seed)"
            )

    @property
    def seeds_of_ablations(self) -> tuple[int, ...]:
        """The training seeds of the ablation stages (``ablation_seeds``, or the first SAFER-Nav seed)."""
        return self.ablation_seeds or self.safernav_seeds[:1]

    @property
    def methods_random(self) -> tuple[str, ...]:
        return self.random_methods or ("safernav", self.backbone)

    @property
    def spacing(self) -> float:
        return METRIC_WAYPOINT_SPACING * self.frame_stride

    @property
    def fps(self) -> int:
        return FPS // self.frame_stride


SCALES = {
    "demo": StudyScale(
        "demo",
        # the full scale's path at toy size: GNM on conv4 with recovery episodes
        free_runs=3,
        recovery_runs=2,
        backbone="gnm",
        image_encoder="conv4",
        contexts_per_window=4,
        goals_per_context=2,
        backbone_lr=1e-3,
        box_runs=3,
        corridor_length=(6.0, 9.0),
        backbone_steps=40,
        safernav_steps=30,
        nomad_steps=20,
        batch_size=8,
        checkpoints=2,
        robots=("robomaster",),
        trials=1,
        dynamic=(),
        random_trials=2,
        random_length=(6.0, 8.0),
        gate_trials=1,
        goal_at_m=6.0,
        # one step: each held-out pass predicts every held-out frame, the stage's main cost at this size
        distill_steps=1,
        distill_batch_size=4,
        # two seeds and both localizations: the paths of the full scale's protocol, at toy size
        safernav_seeds=(1000, 1001),
        privileged_benchmark=True,
    ),
    "full": StudyScale(
        "full",
        # The gnm_recovery recipe of results/training/README.md, the first trained here to pass G1:
        # distinct corridors x 1 phase (rendering is cheap) plus one recovery episode per run, GNM's
        # early fusion on the conv4 encoder, 16 windows x 4 contexts x 2 goals = 128 pairs per step,
        # AdamW 1e-3, with distance_at_episode_ends (for G2), driven at waypoint 1. The RoboMaster-only
        # backbone stopped at step 3,500 of a cosine planned over 5,500 because later checkpoints cut
        # CY's first corner under the privileged localization's old rule (results/sim_study/gates/
        # retrains); with that rule fixed (nodes ahead only) and three cameras' data, the stage runs
        # the whole cosine, and the study's backbone is the checkpoint chosen on validation trials.
        # 400 expert and 400 recovery runs per robot, the three robots' cameras mixed: trained on the
        # RoboMaster's alone, the backbone cannot drive the TurtleBot4's 69 degree camera (results/sim_study/README.md)
        data_robots=("robomaster", "turtlebot4", "locobot"),
        free_runs=1200,
        recovery_runs=1200,
        max_turns=4,
        box_runs=480,
        phases=1,
        corridor_length=(8.0, 25.0),
        backbone="gnm",
        backbone_steps=5500,
        # NoMaD on GNM's run of steps (its step time against GNM's: results/training/bench_pairs_conv4.log);
        # no released weights can be loaded here
        nomad_steps=3500,
        backbone_lr=1e-3,
        contexts_per_window=4,
        goals_per_context=2,
        backbone_settings=(
            ("scheduler_warmup_steps", 100),
            ("scheduler_decay_steps", 5500),
            ("train_on_episode_starts", False),
            ("batch_norm_momentum", 0.01),
            # the distance head also learns the episodes' last frames, where a topomap's goal image is
            # taken, which G2's localization reads (results/sim_study/gates/retrains)
            ("distance_at_episode_ends", True),
        ),
        checkpoints=11,
        # a shorter fine-tune leaves SAFER-Nav's fresh heads far above GNM's action loss and stuck at the
        # first box, as GNM is (the fine-tune's held-out curve: results/sim_study/README.md)
        safernav_steps=1200,
        # the lighter encoder for training from scratch on a CPU (results/training/README.md); the
        # paper's B0 stays every policy's default
        image_encoder="conv4",
        # Waypoint 1 (0.4 m, 2 s ahead at this data's 1 Hz; ViNT's waypoint 2 at its 4 Hz is 0.75 s): at
        # waypoint 2 this backbone cuts CY's first corner and fails G1, at 1 it meets G1 and G2, and
        # SAFER-Nav collides less (results/sim_study/gates/retrains, blend_sweep/waypoint_1)
        waypoint_index=1,
        # the paper's protocol: each method localizes on the topomap by its own distances (ViNT's, as the
        # paper's robots run) in the primary tables; privileged localization, which keeps the comparison
        # about avoidance alone, is the second
        benchmark_localization="policy",
        privileged_benchmark=True,
        trials=10,
        safernav_seeds=(1000, 1001, 1002),
        # the camera-only networks' shared budget: each network distilled in about a quarter of an hour
        # on the study's machine (results/sim_study/README.md gives the measured stage times)
        distill_steps=400,
        distill_batch_size=32,
        # one process until two workers are measured faster on an idle machine (bench_benchmark_workers)
        benchmark_workers=1,
    ),
}
