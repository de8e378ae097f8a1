"""Closed-loop navigation runs: ViNT's deployment loop (``navigate.py``) in the corridor simulator.

Per 4 Hz step: render the camera frame (and its exact mask and depth), hand it to the method's
adapter (``adapters.py``: for policies the deployment ``Navigator`` scores the topomap nodes within
the radius of the last localization with the policy's distances, switches subgoal at the close
threshold and turns waypoint 2 into (v, w) with ViNT's PD controller), then drive 0.25 s.

An episode ends when the adapter claims the goal node (success iff the robot is within 0.75 m
of the goal node), when it is stuck (no 0.2 m of route progress for 20 s) or at the timeout (3 x the
expert's traversal time); see ``env.CorridorTask``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from lerobot_safernav.sim.env import CorridorTask

from .adapters import Adapter, Decision, act_batched


@dataclass
class EpisodeResult:
    """One trial of one method: the paper's metrics plus what the plots need."""

    method: str
    robot: str
    env: str
    trial: int
    obstacle_seed: int
    success: bool
    end_reason: str
    collisions: int  # onsets of contact with an obstacle (a box or the moving robot): the paper's
    wall_contacts: int  # onsets of contact with a wall
    moving_obstacle_collisions: int  # onsets of contact with the moving obstacle (dynamic scenarios)
    moving_obstacle_seen: bool | None  # it came within view (None: no moving obstacle)
    path_length: float  # m
    time: float  # s of simulated time
    steps: int
    progress: float  # m of route progress reached
    distance_to_goal: float  # m at the end
    reference_length: float  # m: the planner's path from the start to the goal node (SPL's L_i)
    wall_time: float  # s of computation
    trajectory: np.ndarray = field(repr=False)  # (T + 1, 3) poses
    collision_points: np.ndarray = field(repr=False)  # (C, 2) robot centre at each collision onset
    collision_kinds: list[str] = field(repr=False)  # (C,) "box" or "robot" per collision onset
    wall_contact_points: np.ndarray = field(repr=False)  # (K, 2) robot centre at each wall-contact onset
    closest_nodes: np.ndarray = field(repr=False)  # (T,) localization after each decision
    gammas: np.ndarray = field(repr=False)  # (T,) blend weight (NaN when none)
    corrections: np.ndarray = field(repr=False)  # (T,) CARE rotation [rad] (NaN when none)
    obstacle_xy: np.ndarray = field(repr=False)  # (T, 2) the moving obstacle (empty when none)

    def summary(self) -> dict:
        """JSON-friendly metrics (no per-step arrays)."""
        out = asdict(self)
        for key in (
            "trajectory",
            "collision_points",
            "collision_kinds",
            "wall_contact_points",
            "closest_nodes",
            "gammas",
            "corrections",
            "obstacle_xy",
        ):
            out.pop(key)
        return out

    def arrays(self) -> dict:
        return {
            "trajectory": np.round(self.trajectory, 4).tolist(),
            "collision_points": np.round(self.collision_points, 4).tolist(),
            "collision_kinds": list(self.collision_kinds),
            "wall_contact_points": np.round(self.wall_contact_points, 4).tolist(),
            "closest_nodes": self.closest_nodes.tolist(),
            "gammas": [None if np.isnan(g) else round(float(g), 4) for g in self.gammas],
            "corrections": [None if np.isnan(c) else round(float(c), 4) for c in self.corrections],
            "obstacle_xy": np.round(self.obstacle_xy, 4).tolist(),
        }


def _value(x: float | None) -> float:
    return np.nan if x is None else float(x)


def run_episode(
    task: CorridorTask,
    adapter: Adapter,
    *,
    obstacle_seed: int,
    start_seed: int,
    trial: int = 0,
    env_name: str | None = None,
) -> EpisodeResult:
    """Reset ``task`` for one trial and drive it with ``adapter`` until the episode ends."""
    return run_episodes([task], [adapter], [(obstacle_seed, start_seed, trial)], env_name=env_name)[0]


def run_episodes(
    tasks: list[CorridorTask],
    adapters: list[Adapter],
    trials: list[tuple[int, int, int]],
    *,
    env_name: str | None = None,
) -> list[EpisodeResult]:
    """Run independent trials in lockstep: ``tasks[i]`` driven by ``adapters[i]`` for trial
    ``trials[i] = (obstacle_seed, start_seed, trial)``. Each step renders every running trial, then
    ``act_batched`` runs the policies with one network batch per policy for all of them; a trial
    that ends drops out. The same code runs a single trial (:func:`run_episode`), so batched and
    separate runs differ only by the network's batching (float rounding). ``wall_time`` of each
    result is the batch's wall time divided by the number of trials.

    Torch's global generator runs from :func:`batch_seed` of the trials (the caller's state is
    restored after). NoMaD's DDPM noise comes from it, so the same batch of trials gives the same
    results whatever ran before it in the process (other methods, other batches), as the
    deterministic policies do; a NoMaD trial run alone draws other noise than in a batch."""
    import torch  # lazily, as the adapters do: the scripted references and the CLI's parsing need none

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(batch_seed(trials))
        return _run_in_lockstep(tasks, adapters, trials, env_name)


def batch_seed(trials: list[tuple[int, int, int]]) -> int:
    """One seed for a batch of trials, from their (obstacle seed, start seed, trial) triples."""
    entropy = [int(value) & 0xFFFFFFFF for trial in trials for value in trial]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def _run_in_lockstep(
    tasks: list[CorridorTask],
    adapters: list[Adapter],
    trials: list[tuple[int, int, int]],
    env_name: str | None,
) -> list[EpisodeResult]:
    started = time.perf_counter()
    for task, adapter, (obstacle_seed, start_seed, _) in zip(tasks, adapters, trials):
        task.reset(obstacle_seed, np.random.default_rng(start_seed))
        adapter.reset(task)
    decisions: list[list[Decision]] = [[] for _ in tasks]
    running = [i for i, task in enumerate(tasks) if not task.done]
    while running:
        chosen = act_batched([adapters[i] for i in running], [tasks[i].observe() for i in running])
        for i, decision in zip(running, chosen):
            decisions[i].append(decision)
            apply_decision(tasks[i], decision)
        running = [i for i in running if not tasks[i].done]
    wall = (time.perf_counter() - started) / max(len(tasks), 1)
    return [
        _result(task, adapter, trial, decisions[i], env_name, wall)
        for i, (task, adapter, trial) in enumerate(zip(tasks, adapters, trials))
    ]


def apply_decision(task: CorridorTask, decision: Decision) -> None:
    """One step of a trial: a failure ends it, a goal claim ends it (a success only at the goal),
    otherwise the robot drives (v, w)."""
    if decision.failure is not None:
        task.abort(decision.failure)
    elif decision.reached_goal:
        task.claim_goal()
    else:
        task.step(decision.v, decision.w)


def _result(
    task: CorridorTask,
    adapter: Adapter,
    trial: tuple[int, int, int],
    decisions: list[Decision],
    env_name: str | None,
    wall_time: float,
) -> EpisodeResult:
    metrics = task.metrics()
    return EpisodeResult(
        method=adapter.name,
        robot=task.robot_spec.name,
        env=env_name or task.spec.name,
        trial=trial[2],
        obstacle_seed=int(trial[0]),
        success=metrics["is_success"],
        end_reason=metrics["end_reason"],
        collisions=metrics["collisions"],
        wall_contacts=metrics["wall_contacts"],
        moving_obstacle_collisions=metrics["moving_obstacle_collisions"],
        moving_obstacle_seen=task.trace.moving_obstacle_seen if task.layout.dynamic is not None else None,
        path_length=metrics["path_length"],
        time=metrics["time"],
        steps=task.steps,
        progress=metrics["progress"],
        distance_to_goal=metrics["distance_to_goal"],
        reference_length=task.reference_path_length(),
        wall_time=wall_time,
        trajectory=np.array(task.trace.poses),
        collision_points=np.array(task.trace.collision_points).reshape(-1, 2),
        collision_kinds=list(task.trace.collision_kinds),
        wall_contact_points=np.array(task.trace.wall_contact_points).reshape(-1, 2),
        closest_nodes=np.array([d.closest_node for d in decisions], dtype=np.int64),
        gammas=np.array([_value(d.gamma) for d in decisions]),
        corrections=np.array([_value(d.correction) for d in decisions]),
        obstacle_xy=np.array(task.trace.obstacle_xy).reshape(-1, 2),
    )
