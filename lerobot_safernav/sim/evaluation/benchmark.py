"""``safernav-sim benchmark``: the paper's closed-loop tables, in the corridor simulator.

For every robot x environment (TE, CY) it runs N trials of every method (same obstacle layouts and
start poses for every method: paired trials), and for the dynamic scenarios (CY with a moving
robot, RoboMaster by default as in the paper) N more. It writes to ``<out>/``:

* ``tables.md`` (also printed): Table 1 (static: goal %, collisions per run, distance and time as
  mean +- std, as the paper over the successful runs, ``N/A`` without one), Table 2 (dynamic: trials
  with a collision out of N), the ablation table (full model vs direct path only vs seg-only branch
  only, when those checkpoints are given) and a run-details table (collisions over all runs, how
  the runs ended);
* ``results.json``: settings, every episode's metrics and per-step arrays, the aggregates;
* ``scatter.png``: goal rate vs collisions per run, one panel per robot x environment (the paper's
  Fig. 4);
* ``trajectories/<robot>_<env>_trial<k>.png``: every method's path of that trial over the corridor
  map, with collisions marked.

Methods: ``safernav``, ``vint``, ``vint+care`` (ViNT + CARE's APF on simulated depth), ``nomad``,
``nomad+care`` (CARE rotates each of NoMaD's 8 samples and follows the one turning least), the
camera-only ``+care-camera`` rows (CARE on a distilled depth network's estimate, ``--depth``),
``safernav-direct`` / ``safernav-seg`` (the ablations, their own checkpoints), and the privileged
references ``oracle`` (A* on the true map) and ``route`` (blind pure pursuit on the topomap route);
they are defined in ``methods``, and ``benchmark_report`` writes the tables and plots.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.env import TOPOMAP_EVERY, CorridorTask, ScenarioSpec, TaskSettings, trial_seed

from .adapters import (
    Adapter,
    CareAdapter,
    LocalizationSettings,
    OracleAdapter,
    PolicyAdapter,
    RouteFollowerAdapter,
    load_policy,
)
from .benchmark_report import (
    ablation_table,
    details_table,
    dynamic_table,
    report_path,
    save_scatter,
    save_trajectories,
    static_table,
)
from .methods import (
    ABLATION_SWITCHES,
    CHECKPOINT_TYPES,
    METHODS,
    ROBOT_LABELS,
    ROLES,
)
from .runner import EpisodeResult, run_episodes
from .stats import bootstrap_mean_interval, spl, wilson_interval

LOCALIZATIONS = ("policy", "privileged")


@dataclass
class BenchmarkSettings:
    robots: list[str] = field(default_factory=lambda: ["robomaster", "turtlebot4", "locobot"])
    envs: list[str] = field(default_factory=lambda: ["te", "cy"])
    trials: int = 10
    obstacles: bool = True  # False: the obstacle-free corridors (the gates' check that a policy navigates)
    random_length_range: tuple[float, float] | None = None  # route lengths of the "random" env (None: 8-25 m)
    dynamic: list[str] = field(default_factory=lambda: ["corner_appear", "front_approach"])
    dynamic_robots: list[str] = field(default_factory=lambda: ["robomaster"])
    dynamic_trials: int | None = None  # None: ``trials``
    seed: int = 0
    # How each policy is driven; None: the policy's own config (saved with its checkpoint)
    radius: int | None = None
    close_threshold: float | None = None
    waypoint_index: int | None = None
    topomap_every: int = TOPOMAP_EVERY
    goal_at_m: float | None = None
    timeout_factor: float = 3.0
    stuck_seconds: float = 20.0
    localization: str = "policy"  # "policy": ViNT's protocol; "privileged": the env's / lerobot-eval's
    encoder_dtype: str = (
        "float32"  # "bfloat16": every policy's encoders under bf16 autocast (faster on AMX CPUs)
    )
    segmenter: str | None = None
    """``make_segmenter`` spec of the masks of method ``safernav-segmenter`` (e.g. ``distilled:DIR``)."""
    depth: str | None = None
    """``make_depth_source`` spec of the depth of the ``+care-camera`` methods (``distilled:DIR``, a
    ``safernav-distill-depth`` folder)."""
    device: str = "cpu"
    plots: bool = True
    workers: int = 1
    """Processes the episode batches run in (1: this one), each with this process's torch threads / N:
    the results are the same for any number where the threads per process are (1 thread each, the
    CLI's default, as tested); torch's kernels may round the last float bits differently at another
    thread count."""

    def __post_init__(self) -> None:
        if self.localization not in LOCALIZATIONS:
            raise ValueError(f"localization must be one of {LOCALIZATIONS}, got {self.localization!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


# --------------------------------------------------------------------------------------------
# Checkpoints and adapters


def check_checkpoint_role(path: str | Path, role: str) -> dict:
    """The checkpoint's ``config.json`` if its type (and, for SAFER-Nav, its ablation switches)
    fit ``role``; raises ``ValueError`` naming the mismatch."""
    from lerobot_safernav.policies.configuration_navigation import load_policy_config

    config = load_policy_config(str(path))
    if config.type != CHECKPOINT_TYPES[role]:
        raise ValueError(
            f"{ROLES[role].flag} {path}: a '{config.type}' checkpoint, expected '{CHECKPOINT_TYPES[role]}'"
        )
    for name, expected in ABLATION_SWITCHES.get(role, {}).items():
        if getattr(config, name) != expected:
            raise ValueError(
                f"{ROLES[role].flag} {path}: {name}={getattr(config, name)}, expected {expected}"
            )
    return {"type": config.type, **{k: getattr(config, k) for k in ABLATION_SWITCHES.get(role, {})}}


def make_adapter(
    method: str,
    robot: str,
    policies: dict,
    localization: LocalizationSettings,
    mode: str = "policy",
    segmenter=None,
    depth_model=None,
) -> Adapter:
    """The adapter of ``method`` for ``robot``; ``policies``: role -> (policy, preprocessor);
    ``mode``: localization by the policy's distances (ViNT) or privileged (the env's); ``segmenter``:
    the masks of a ``segmented`` method; ``depth_model``: the depth of a ``camera_depth`` method."""
    spec = METHODS[method]
    if method == "oracle":
        return OracleAdapter()
    if method == "route":
        return RouteFollowerAdapter()
    policy, _ = policies[spec.checkpoint]
    privileged = mode == "privileged"
    if spec.camera_depth and depth_model is None:
        raise ValueError(f"method {method} needs a depth network (--depth distilled:DIR)")
    if spec.care:
        return CareAdapter(
            policy,
            method,
            robot,
            localization,
            privileged=privileged,
            depth_model=depth_model if spec.camera_depth else None,
        )
    if spec.segmented and segmenter is None:
        raise ValueError(f"method {method} needs a segmenter (--segmenter, e.g. distilled:DIR)")
    return PolicyAdapter(
        policy, method, localization, privileged=privileged, segmenter=segmenter if spec.segmented else None
    )


def trial_seeds(seed: int, env: str, trials: int) -> list[tuple[int, int, int]]:
    """(obstacle seed, start seed, trial) of each trial of ``env``, as every method runs them."""
    return [(trial_seed(seed, env, t, 0), trial_seed(seed, env, t, 1), t) for t in range(trials)]


# --------------------------------------------------------------------------------------------
# Aggregates and tables


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return float(np.mean(values)), float(np.std(values)) if len(values) > 1 else None


def aggregate(results: list[EpisodeResult]) -> dict:
    """Paper metrics of one method in one setting. Collisions (with obstacles: boxes and the moving
    robot), distance and time over the successful runs (the paper's Table 1, N/A without one);
    collisions over all runs too; wall contacts apart; with a moving obstacle, the trials that met it
    (it came within view, or was touched) and those of them with a collision with it (the paper's
    Table 2); and what the paper leaves out: 95 % intervals (Wilson for rates, bootstrap for
    collisions per run) and SPL."""
    successes = [r for r in results if r.success]
    met = [r for r in results if r.moving_obstacle_seen]
    dist_mean, dist_std = _mean_std([r.path_length for r in successes])
    time_mean, time_std = _mean_std([r.time for r in successes])
    with_collision = sum(r.collisions > 0 for r in results)
    return {
        "trials": len(results),
        "successes": len(successes),
        "goal_rate": len(successes) / len(results) if results else 0.0,
        "goal_rate_ci95": wilson_interval(len(successes), len(results)),
        "collisions_per_run_ci95": bootstrap_mean_interval([r.collisions for r in results]),
        "trials_with_collision_ci95": wilson_interval(with_collision, len(results)),
        "spl": spl(
            [r.success for r in results],
            [r.reference_length for r in results],
            [r.path_length for r in results],
        ),
        "collisions_per_success": float(np.mean([r.collisions for r in successes])) if successes else None,
        "collisions_per_run": float(np.mean([r.collisions for r in results])) if results else None,
        "trials_with_collision": with_collision,
        "wall_contacts_per_run": float(np.mean([r.wall_contacts for r in results])) if results else None,
        "wall_contacts_per_run_ci95": bootstrap_mean_interval([r.wall_contacts for r in results]),
        "trials_with_wall_contact": sum(r.wall_contacts > 0 for r in results),
        "moving_obstacle_met": len(met),
        "moving_obstacle_not_reached": sum(r.moving_obstacle_seen is False for r in results),
        "trials_with_moving_obstacle_collision": sum(r.moving_obstacle_collisions > 0 for r in met),
        "distance_mean": dist_mean,
        "distance_std": dist_std,
        "time_mean": time_mean,
        "time_std": time_std,
        "end_reasons": dict(Counter(r.end_reason for r in results)),
    }


# --------------------------------------------------------------------------------------------
# The run


@dataclass
class BenchmarkReport:
    results: list[EpisodeResult]
    static: dict  # robot -> ENV -> method -> aggregate
    dynamic: dict  # robot -> scenario -> method -> aggregate
    tables: str
    wall_time: float


def _task_settings(s: BenchmarkSettings, height: int, width: int) -> TaskSettings:
    return TaskSettings(
        height=height,
        width=width,
        topomap_every=s.topomap_every,
        goal_at_m=s.goal_at_m,
        timeout_factor=s.timeout_factor,
        stuck_seconds=s.stuck_seconds,
    )


def render_size(policies: dict) -> tuple[int, int]:
    """(H, W) the simulator renders camera frames at for these checkpoints (``envs.configs.sim_frame_size``:
    their stored training frame size, as ``lerobot-eval``'s env renders); one size for all of them.
    Without checkpoints (scripted methods only): ViNT's 85x64."""
    from lerobot_safernav.envs.configs import sim_frame_size

    sizes = {sim_frame_size(p.config) for p, _ in policies.values()}
    if len(sizes) > 1:
        raise ValueError(f"the checkpoints were trained on frames of different sizes {sorted(sizes)} (H, W)")
    return sizes.pop() if sizes else (64, 85)


def static_scenario(env: str, settings: BenchmarkSettings) -> ScenarioSpec:
    """The scenario of static env ``env`` ("te", "cy", "random") under ``settings``."""
    # randomized corridors are held out: a new corridor per trial, with out-of-distribution boxes as TE/CY's
    kwargs = (("ood", True),) if env == "random" else ()
    if env == "random" and settings.random_length_range is not None:
        kwargs += (("length_range", tuple(settings.random_length_range)),)
    return ScenarioSpec(env, obstacles=settings.obstacles, layout_kwargs=kwargs)


@dataclass(frozen=True)
class EpisodeBatch:
    """The unit of work of a benchmark run: every trial of one method in one robot x scenario, run as
    one lockstep batch (``runner.run_episodes``). Its episodes are a function of these fields and the
    run's settings alone (the trials' seeds, torch's generator seeded from them per batch, fresh tasks
    and adapters), so a worker process runs it exactly as the sequential run does."""

    label: str  # the env's name in the results: "TE", "CY", "CY-corner_appear", ...
    spec: ScenarioSpec
    robot: str
    method: str
    trials: int

    def describe(self) -> str:
        trials = "trial 0" if self.trials == 1 else f"trials 0-{self.trials - 1}"
        return f"method {self.method}, robot {self.robot}, env {self.label}, {trials}"


class EpisodeError(RuntimeError):
    """An episode batch failed; the message names it (method, robot, env, trials) and the cause."""


class EpisodeInputError(EpisodeError, ValueError):
    """An :class:`EpisodeError` caused by a ``ValueError`` or ``OSError`` (bad input, e.g. an unknown
    robot): a console script prints it as one line, as it does the cause (``cli_errors``)."""


@dataclass
class Resources:
    """What the episodes run with, loaded once per process: role -> (policy, preprocessor), the
    segmenter of the ``segmented`` methods, the depth network of the ``camera_depth`` ones."""

    policies: dict
    segmenter: object = None
    depth_model: object = None


def load_resources(checkpoints: dict[str, str], methods: list[str], settings: BenchmarkSettings) -> Resources:
    """Load the checkpoints, segmenter and depth network ``methods`` need (validated by ``run_benchmark``)."""
    needed = sorted({METHODS[m].checkpoint for m in methods} - {None})
    resources = Resources({role: load_policy(checkpoints[role], settings.device) for role in needed})
    if any(METHODS[m].segmented for m in methods):
        from lerobot_safernav.segmentation.segmenters import make_segmenter

        resources.segmenter = make_segmenter(settings.segmenter, device=settings.device, batch_size=1)
    if any(METHODS[m].camera_depth for m in methods):
        from lerobot_safernav.segmentation.depth_net import make_depth_source

        resources.depth_model = make_depth_source(settings.depth, device=settings.device, batch_size=1)
    return resources


def run_batch(
    batch: EpisodeBatch, resources: Resources, settings: BenchmarkSettings, size: tuple[int, int]
) -> list[EpisodeResult]:
    """The episodes of ``batch`` in trial order; a failure raises :class:`EpisodeError` naming the batch."""
    seeds = trial_seeds(settings.seed, batch.label, batch.trials)
    localization = LocalizationSettings(
        settings.radius,
        settings.close_threshold,
        settings.waypoint_index,
        encoder_dtype=settings.encoder_dtype,
    )
    try:
        tasks = [CorridorTask(batch.spec, batch.robot, _task_settings(settings, *size)) for _ in seeds]
        adapters = [
            make_adapter(
                batch.method,
                batch.robot,
                resources.policies,
                localization,
                settings.localization,
                resources.segmenter,
                resources.depth_model,
            )
            for _ in seeds
        ]
        return run_episodes(tasks, adapters, seeds, env_name=batch.label)
    except Exception as error:
        cause = str(error).strip().splitlines()
        message = f"{type(error).__name__}: {cause[0]}" if cause else type(error).__name__
        kind = EpisodeInputError if isinstance(error, (ValueError, OSError)) else EpisodeError
        raise kind(f"benchmark episodes {batch.describe()} failed: {message}") from error


# The worker process's resources (loaded once by _start_worker) and the settings its batches run with.
_WORKER: dict = {}


def _start_worker(
    checkpoints: dict[str, str], methods: list[str], settings: BenchmarkSettings, size, threads: int
) -> None:
    import signal

    import torch

    # Ctrl-C is the parent's to handle (it ends the pool); a worker would only print a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER.update(resources=load_resources(checkpoints, methods, settings), settings=settings, size=size)
    torch.set_num_threads(threads)  # after loading: a policy's constructor sets its own by the load


def _run_in_worker(batch: EpisodeBatch) -> list[EpisodeResult]:
    return run_batch(batch, _WORKER["resources"], _WORKER["settings"], _WORKER["size"])


def _stop_pool(pool) -> None:
    """End ``pool`` now: pending batches cancelled, running ones killed (shutdown alone waits for them)."""
    # ProcessPoolExecutor has no public way to end running tasks before Python 3.14's terminate_workers
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join()


def finished_batches(
    batches: list[EpisodeBatch],
    checkpoints: dict[str, str],
    methods: list[str],
    settings: BenchmarkSettings,
    resources: Resources,
    size: tuple[int, int],
):
    """(index, episodes) of each batch as it finishes: in order in this process (``settings.workers``
    1, or a single batch), else in up to ``settings.workers`` spawned processes that load the networks
    once each and share this process's torch threads; on an error or Ctrl-C the pool is ended before
    it propagates."""
    workers = min(settings.workers, len(batches))
    if workers <= 1:
        for index, batch in enumerate(batches):
            yield index, run_batch(batch, resources, settings, size)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    import torch

    threads = max(1, torch.get_num_threads() // workers)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        # spawn: fresh interpreters, safe with CUDA and torch's thread pools, which a fork is not
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(checkpoints, methods, settings, size, threads),
    )
    try:
        futures = {pool.submit(_run_in_worker, batch): index for index, batch in enumerate(batches)}
        for future in as_completed(futures):
            yield futures[future], future.result()
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown()


def run_benchmark(
    checkpoints: dict[str, str], methods: list[str], settings: BenchmarkSettings, out_dir: str | Path
) -> BenchmarkReport:
    """Run every method in every setting, write tables / JSON / plots to ``out_dir``. The episode
    batches run in ``settings.workers`` processes; results, tables and plots are the same for any
    number at the same torch threads per process (wall times aside)."""
    from tqdm.auto import tqdm

    started = time.perf_counter()
    out = Path(out_dir)
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; expected some of {list(METHODS)}")
    needed = {METHODS[m].checkpoint for m in methods} - {None}
    missing = sorted(r for r in needed if not checkpoints.get(r))
    if missing:
        raise ValueError(f"methods {methods} need the checkpoints {[ROLES[r].flag for r in missing]}")
    if any(METHODS[m].segmented for m in methods) and not settings.segmenter:
        raise ValueError(f"methods {methods} need --segmenter (e.g. distilled:DIR) for their masks")
    if any(METHODS[m].camera_depth for m in methods) and not settings.depth:
        raise ValueError(f"methods {methods} need --depth (e.g. distilled:DIR) for CARE's depth")
    checkpoint_info = {
        role: {"path": report_path(checkpoints[role]), **check_checkpoint_role(checkpoints[role], role)}
        for role in sorted(needed)
    }
    resources = load_resources(checkpoints, methods, settings)
    if resources.segmenter is not None:
        checkpoint_info["segmenter"] = {"spec": settings.segmenter, **resources.segmenter.provenance()}
    if resources.depth_model is not None:
        checkpoint_info["depth"] = {"spec": settings.depth, **resources.depth_model.provenance()}
    size = render_size(resources.policies)
    dynamic_trials = settings.trials if settings.dynamic_trials is None else settings.dynamic_trials
    scenarios = [
        (env.upper(), static_scenario(env, settings), robot, settings.trials)
        for robot in settings.robots
        for env in settings.envs
    ]
    if dynamic_trials > 0:
        for robot in settings.dynamic_robots:
            for scenario in settings.dynamic:
                spec = ScenarioSpec("cy", obstacles=False, dynamic=scenario)
                scenarios.append((spec.name, spec, robot, dynamic_trials))
    batches = [EpisodeBatch(label, spec, robot, m, n) for label, spec, robot, n in scenarios for m in methods]
    episodes: list[list[EpisodeResult] | None] = [None] * len(batches)
    left = [len(methods)] * len(scenarios)  # batches still running per scenario
    total = sum(batch.trials for batch in batches)
    counter = 0
    finished = finished_batches(batches, checkpoints, methods, settings, resources, size)
    # closing: an error here (or Ctrl-C) ends the worker pool at once, not when the generator is collected
    with tqdm(total=total, desc="benchmark", unit="episode") as bar, contextlib.closing(finished):
        for index, results in finished:
            episodes[index] = results
            for result in results:
                counter += 1
                bar.write(
                    f"[{counter}/{total}] {result.robot} {result.env} trial {result.trial} {result.method}: "
                    f"{'goal' if result.success else result.end_reason}, {result.collisions} coll., "
                    f"{result.wall_contacts} wall, {result.path_length:.1f} m, "
                    f"{result.time:.0f} s sim, {result.wall_time:.1f} s wall per trial"
                )
            bar.update(len(results))
            scenario = index // len(methods)
            left[scenario] -= 1
            if not left[scenario] and settings.plots:
                first = scenario * len(methods)
                plot_trials(scenarios[scenario], episodes[first : first + len(methods)], settings, size, out)
    results = []
    for scenario in range(len(scenarios)):
        group = episodes[scenario * len(methods) : (scenario + 1) * len(methods)]
        # by trial, then in the order of the methods (a trial's rows side by side)
        results += [r for trial in zip(*group) for r in trial]
    report = summarize(results, methods, settings, time.perf_counter() - started)
    write_outputs(out, report, methods, settings, checkpoint_info)
    return report


def plot_trials(
    scenario: tuple[str, ScenarioSpec, str, int],
    episodes: list[list[EpisodeResult]],
    settings: BenchmarkSettings,
    size: tuple[int, int],
    out: Path,
) -> None:
    """One trajectory plot per trial of a robot x scenario: every method's path over the trial's map."""
    label, spec, robot, trials = scenario
    task = CorridorTask(spec, robot, _task_settings(settings, *size))
    for trial, (obstacle_seed, start_seed, _) in enumerate(trial_seeds(settings.seed, label, trials)):
        task.reset(obstacle_seed, np.random.default_rng(start_seed))  # the trial's layout, for the map
        title = f"{ROBOT_LABELS.get(robot, robot)} {label}, trial {trial} (obstacle seed {obstacle_seed})"
        save_trajectories(
            out / "trajectories" / f"{robot}_{label}_trial{trial}.png",
            task.layout,
            [method_episodes[trial] for method_episodes in episodes],
            title,
            nodes=task.recorded.node_poses,
        )


def summarize(
    results: list[EpisodeResult], methods: list[str], settings: BenchmarkSettings, wall_time: float
) -> BenchmarkReport:
    groups: dict[tuple[str, str, str], list[EpisodeResult]] = defaultdict(list)
    for r in results:
        groups[(r.robot, r.env, r.method)].append(r)
    aggregates = {key: aggregate(group) for key, group in groups.items()}
    static = {
        robot: {
            env.upper(): {m: aggregates[(robot, env.upper(), m)] for m in methods} for env in settings.envs
        }
        for robot in settings.robots
        if settings.envs
        and all((robot, env.upper(), m) in aggregates for env in settings.envs for m in methods)
    }
    dynamic = {
        robot: {s: {m: aggregates[(robot, f"CY-{s}", m)] for m in methods} for s in settings.dynamic}
        for robot in settings.dynamic_robots
        if settings.dynamic
        and all((robot, f"CY-{s}", m) in aggregates for s in settings.dynamic for m in methods)
    }
    route = (
        "full routes"
        if settings.goal_at_m is None
        else f"routes cut at the first topomap node {settings.goal_at_m:g} m along"
    )
    localization = (
        "ViNT's topomap localization by the policies' distances"
        if settings.localization == "policy"
        else "privileged localization (subgoal from the true route position, as the env gives lerobot-eval)"
    )
    parts = [
        f"Closed loop in the corridor simulator: {localization}; {driving_description(settings)}; {route}; "
        f"timeout {settings.timeout_factor:g} x the expert's time, stuck after {settings.stuck_seconds:g} s "
        f"without 0.2 m of progress; seed {settings.seed}."
    ]
    if static:
        parts.append(static_table(static, methods, list(static), settings.envs))
    for robot in dynamic:
        parts.append(dynamic_table(dynamic, methods, robot, settings.dynamic))
    if static and sum(m in methods for m in ("safernav", "safernav-direct", "safernav-seg")) >= 2:
        parts.append(ablation_table(static, methods, list(static), settings.envs))
    parts.append(details_table(aggregates))
    minutes = wall_time / 60
    workers = f", {settings.workers} worker processes" if settings.workers > 1 else ""
    parts.append(
        f"{len(results)} episodes in {minutes:.1f} min wall time{workers} "
        f"({sum(r.steps for r in results)} steps, {sum(r.steps for r in results) / max(wall_time, 1e-9):.1f} steps/s)."
    )
    return BenchmarkReport(results, static, dynamic, "\n\n".join(parts) + "\n", wall_time)


def driving_description(settings: BenchmarkSettings) -> str:
    """ "radius 4, close threshold 3, waypoint 1"; a setting left to the policies says so."""
    own = "each policy's own"
    radius = own if settings.radius is None else settings.radius
    threshold = own if settings.close_threshold is None else f"{settings.close_threshold:g}"
    waypoint = own if settings.waypoint_index is None else settings.waypoint_index
    return f"radius {radius}, close threshold {threshold}, waypoint {waypoint}"


def _settings_json(settings: BenchmarkSettings) -> dict:
    # workers changes how fast the episodes run, not what they give: left out, so that a results.json
    # reads the same (and a resumed sweep matches it) for any number of them
    return {k: v for k, v in asdict(settings).items() if k != "workers"}


def write_outputs(
    out: Path, report: BenchmarkReport, methods: list[str], settings: BenchmarkSettings, checkpoint_info: dict
) -> None:
    (out / "tables.md").write_text(report.tables)
    payload = {
        "settings": _settings_json(settings),
        "methods": {m: METHODS[m].label for m in methods},
        "checkpoints": checkpoint_info,
        "static": report.static,
        "dynamic": report.dynamic,
        "wall_time_s": report.wall_time,
        "episodes": [{**r.summary(), **r.arrays()} for r in report.results],
    }
    (out / "results.json").write_text(json.dumps(payload, indent=1, default=_json_default))
    if settings.plots and report.static:
        save_scatter(out / "scatter.png", report.static, methods, list(report.static), settings.envs)


def _json_default(value):
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and math.isnan(value):
        return None
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
