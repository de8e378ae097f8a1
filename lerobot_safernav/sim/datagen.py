"""Simulated training data: expert episodes in randomized corridors, written as a SAFER-Nav
LeRobotDataset through :mod:`lerobot_safernav.schema`.

Each expert run is one :func:`~lerobot_safernav.sim.world.random_layout` (its own seed) driven by
:func:`~lerobot_safernav.sim.world.expert.run_expert` at 4 Hz and 0.2 m/s, so consecutive frames are
0.05 m apart. With ``frame_stride`` k (1, 2 or 4) every k-th frame is kept, so the dataset's frames are
k x 0.05 m and 1/k x 0.25 s apart (fps 4 / k), and the k phases of one run become k episodes (no
rendered frame is wasted). k = 4 gives 0.2 m per step, close to HuRoN's 0.255 m, so a policy's 6
context frames span 1 m and its 20 goal steps 4 m, as ViNT's do on HuRoN; at 0.05 m per step they
would span 0.25 m and 1 m. The spacing and rate are recorded in the dataset
(``metric_waypoint_spacing``, fps). Runs where the expert collides or misses the goal, or whose
episodes would be shorter than ``min_frames``, are replaced by a fresh layout.
``recovery_runs`` adds recovery episodes on the same corridors: the robot starts on the route, veers
off within the first ``recovery_context`` (strided) frames, which training only uses as context,
and the expert brings it back (:func:`~lerobot_safernav.sim.world.expert.recovery_start`); the data a
learned policy needs once it has drifted towards a wall, which the expert alone never shows.
``<root>/sim_episodes.json`` records the layout seed (and run, phase) of every episode, so any frame can be
re-rendered (:func:`episode_layout`) and checked against the stored one; poses are rendered at
their float32 values, exactly as the dataset stores them.
``robots``: run i is driven and rendered as ``robots[i % len(robots)]`` (its camera, footprint and
the expert's path for that footprint), and its recovery episodes as their corridor's robot, so one
dataset can mix the paper's three cameras, as ViNT's and GNM's training mixes robots; each
episode's robot is in the sidecar, and the dataset's ``robot_type`` joins the names with ``+``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.expert import recovery_start, run_expert
from lerobot_safernav.sim.world.layouts import Layout, make_layout, random_layout
from lerobot_safernav.sim.world.planning import NoPathError
from lerobot_safernav.sim.world.render import Renderer

from .. import schema

FPS = 4  # the expert's control rate
METRIC_WAYPOINT_SPACING = 0.05  # m per control step: 0.2 m/s x 0.25 s
FRAME_STRIDES = (1, 2, 4)  # LeRobot stores an integer fps: 4 / stride
SIDECAR = "sim_episodes.json"


def layout_seed(seed: int, episode: int, attempt: int) -> int:
    """Seed of the layout tried for ``episode`` at ``attempt`` (independent streams per pair)."""
    return int(np.random.SeedSequence([seed, episode, attempt]).generate_state(1)[0])


DATA_LAYOUTS = ("random", "te", "cy")  # obstacle-free TE / CY give held-out data in the gates' envs


def episode_layout(entry: dict) -> Layout:
    """Rebuild an episode's layout from its ``sim_episodes.json`` entry."""
    name = entry.get("layout", "random")
    if name != "random":
        return make_layout(name, rng=entry["layout_seed"], obstacles=entry["obstacles"])
    return random_layout(entry["layout_seed"], obstacles=entry["obstacles"], **entry.get("layout_kwargs", {}))


def generate_dataset(
    root: str | Path,
    repo_id: str,
    *,
    num_episodes: int,
    obstacles: bool,
    robots: str | tuple[str, ...] = "robomaster",
    seed: int = 0,
    height: int = schema.DEFAULT_STORED_SIZE[0],
    width: int = schema.DEFAULT_STORED_SIZE[1],
    max_steps: int | None = None,
    min_frames: int = 12,
    max_attempts: int = 20,
    layout_kwargs: dict | None = None,
    steering_noise: float = 0.1,
    frame_stride: int = 1,
    phases: int | None = None,
    progress: bool = True,
    storage: str = schema.DEFAULT_STORAGE,
    layouts: tuple[str, ...] = ("random",),
    recovery_runs: int = 0,
    recovery_context: int = 5,
    recovery_frames: int = 30,
    end_recovery_runs: int = 0,
    end_recovery_span: tuple[float, float] = (0.5, 3.0),
):
    """Write ``num_episodes`` expert runs to a new LeRobotDataset at ``root`` (must not exist), each
    as ``frame_stride`` episodes (see the module docstring).

    ``obstacles``: corridors with 0-13 training-appearance boxes, or obstacle-free corridors.
    ``layout_kwargs`` go to :func:`random_layout` (e.g. ``length_range=(8, 10)`` for small tests).
    ``phases``: how many of a run's ``frame_stride`` phases become episodes (default all); fewer
    phases of more runs give more distinct corridors for the same number of frames.
    ``layouts``: the layout of run i is ``layouts[i % len(layouts)]`` of :data:`DATA_LAYOUTS`
    (``random``, or the benchmark's TE / CY with their own seeds, whose ``layout_kwargs`` do not apply).
    ``min_frames``: the fewest frames of one (strided) episode. ``storage``: ``image`` (PNG) or
    ``video`` (lossless H.264), :data:`lerobot_safernav.schema.STORAGE_FORMATS`.
    ``recovery_runs``: recovery episodes (one phase each) after the expert's, run r on the corridor of
    run r mod ``num_episodes``; the veer ends at frame ``recovery_context`` (a policy's context size,
    5 for vint / safernav / gnm), after which the expert drives up to ``recovery_frames`` frames.
    ``end_recovery_runs``: further recovery episodes, after those, whose veer ends
    ``end_recovery_span`` metres before the route's end (``recovery_start``'s ``before_end``): the
    expert recovers into the goal. They draw from their own seed stream, so the other episodes are
    the same with or without them.
    Returns the finalized dataset.
    """
    if frame_stride not in FRAME_STRIDES:
        raise ValueError(
            f"frame_stride must be one of {FRAME_STRIDES} (LeRobot needs an integer fps = 4 / stride), got {frame_stride}"
        )
    from tqdm.auto import tqdm

    phases = frame_stride if phases is None else phases
    if not 1 <= phases <= frame_stride:
        raise ValueError(f"phases must be 1..frame_stride ({frame_stride}), got {phases}")

    unknown = [name for name in layouts if name not in DATA_LAYOUTS]
    if unknown or not layouts:
        raise ValueError(f"layouts must be some of {DATA_LAYOUTS}, got {list(layouts)}")
    specs = [get_robot(name) for name in ((robots,) if isinstance(robots, str) else robots)]
    if not specs:
        raise ValueError("robots is empty; give at least one of the simulator's robots")
    layout_kwargs = dict(layout_kwargs or {})
    dataset = schema.create_dataset(
        repo_id,
        root,
        height=height,
        width=width,
        fps=FPS // frame_stride,
        metric_waypoint_spacing=METRIC_WAYPOINT_SPACING * frame_stride,
        mask_source=schema.mask_source_record(
            "simulator", exact=True, note="object ids of the raycaster: floor = traversable"
        ),
        robot_type="+".join(spec.name for spec in specs),
        storage=storage,
    )
    entries = []
    renderers = {spec.name: Renderer(spec.camera, height, width) for spec in specs}
    bar = tqdm(
        total=num_episodes,
        desc=f"sim episodes ({'+'.join(spec.name for spec in specs)}, obstacles={obstacles})",
        disable=not progress,
    )
    for episode in range(num_episodes):
        name = layouts[episode % len(layouts)]
        spec = specs[episode % len(specs)]
        for attempt in range(max_attempts):
            entry = {
                "episode_index": episode,
                "layout_seed": layout_seed(seed, episode, attempt),
                "layout": name,
                "obstacles": bool(obstacles),
                "layout_kwargs": layout_kwargs if name == "random" else {},
                "robot": spec.name,
                "height": height,
                "width": width,
            }
            layout = episode_layout(entry)
            try:
                rollout = run_expert(
                    layout,
                    spec,
                    rng=np.random.default_rng(entry["layout_seed"]),
                    render=False,  # the kept frames are rendered below, at their recorded poses
                    max_steps=max_steps,
                    steering_noise=steering_noise,
                )
            except NoPathError:  # no path in this layout: try another one
                continue
            if (
                rollout.reached_goal
                and rollout.collisions == 0
                and rollout.num_frames // frame_stride >= min_frames
            ):
                break
        else:
            raise RuntimeError(f"episode {episode}: no successful expert run in {max_attempts} layouts")
        for phase in range(phases):
            kept = slice(phase, None, frame_stride)
            _write_rollout(
                dataset,
                renderers[spec.name],
                layout,
                rollout,
                kept,
                f"sim run {episode} phase {phase} ({spec.name}, layout seed {entry['layout_seed']})",
            )
            entries.append(
                {
                    **entry,
                    "episode_index": len(entries),
                    "run": episode,
                    "phase": phase,
                    "frame_stride": frame_stride,
                    "num_frames": len(rollout.positions[kept]),
                    "route_length": layout.route_length,
                    "width_m": layout.width,
                    "num_turns": layout.num_turns,
                    "num_boxes": len(layout.obstacle_ids),
                    "path_length": rollout.path_length,
                }
            )
        bar.update(1)
        bar.set_postfix(frames=sum(e["num_frames"] for e in entries))
    bar.close()
    runs = [entry for entry in entries if entry["phase"] == 0]
    skipped, skipped_end = [], []
    kinds = [(run, None) for run in range(recovery_runs)]
    kinds += [(run, tuple(end_recovery_span)) for run in range(end_recovery_runs)]
    for run, before_end in tqdm(kinds, desc="recovery episodes", disable=not progress or not kinds):
        base = runs[run % len(runs)]
        entry = _recovery_episode(
            dataset,
            base,
            seed=seed,
            run=run,
            renderer=renderers[base["robot"]],
            frame_stride=frame_stride,
            context=recovery_context,
            frames=recovery_frames,
            steering_noise=steering_noise,
            max_attempts=max_attempts,
            before_end=before_end,
        )
        if entry is None:  # reported, recorded in the sidecar, and the dataset still written
            (skipped_end if before_end else skipped).append(run)
            name = f"{'end ' if before_end else ''}recovery run {run}"
            tqdm.write(
                f"{name} (corridor of run {base['run']}): no clean draw in {max_attempts} tries, skipped"
            )
            continue
        entries.append({**entry, "episode_index": len(entries)})
    dataset.finalize()
    sidecar = {"seed": seed, "fps": FPS // frame_stride, "frame_stride": frame_stride, "episodes": entries}
    if recovery_runs:
        sidecar["skipped_recovery_runs"] = skipped
    if end_recovery_runs:
        sidecar["skipped_end_recovery_runs"] = skipped_end
    (Path(root) / SIDECAR).write_text(json.dumps(sidecar, indent=1))
    return dataset


def _write_rollout(dataset, renderer: Renderer, layout: Layout, rollout, kept: slice, source: str) -> None:
    """The frames ``kept`` of an expert rollout (driven with ``render=False``) as one episode, rendered
    here at their recorded poses: the frames ``run_expert`` would have rendered (its world is static
    here), without rendering the ``frame_stride - 1`` of every ``frame_stride`` frames a strided
    dataset drops (rendering dominates a rendered run's time)."""
    positions, yaws = rollout.positions[kept], rollout.yaws[kept]
    frames = [
        renderer.render(layout.world, np.array([x, y, yaw]))
        for (x, y), yaw in zip(positions, yaws, strict=True)
    ]
    schema.write_episode(
        dataset,
        np.stack([frame.rgb for frame in frames]),
        np.stack([frame.traversable for frame in frames]),
        positions,
        yaws,
        source=source,
    )


def _recovery_episode(
    dataset,
    base: dict,
    *,
    seed,
    run,
    renderer: Renderer,
    frame_stride,
    context,
    frames,
    steering_noise,
    max_attempts,
    before_end: tuple[float, float] | None = None,
) -> dict | None:
    """Write one recovery episode on ``base``'s corridor; returns its sidecar entry, or None if none
    of ``max_attempts`` draws is clean. Draws whose run collides (the veer hit a wall), has no planned
    path or ends before the veer's first labelled frame are redrawn."""
    layout = episode_layout(base)
    spec = get_robot(base["robot"])
    lead_in = context * frame_stride
    for attempt in range(max_attempts):
        stream = 1_000_003 if before_end is None else 1_000_033  # end recoveries: their own draws
        rng = np.random.default_rng(np.random.SeedSequence([seed, stream, run, attempt]))
        start, veer = recovery_start(
            layout, rng, lead_in_steps=lead_in, speed=spec.max_linear_speed, before_end=before_end
        )
        try:
            rollout = run_expert(
                layout,
                spec,
                rng=rng,
                render=False,
                max_steps=lead_in + frames * frame_stride,
                steering_noise=steering_noise,
                start_pose=start,
                veer=veer,
            )
        except NoPathError:  # no path clears the footprint's inflation from this start: redraw
            continue
        kept = slice(0, None, frame_stride)
        if rollout.collisions == 0 and len(rollout.positions[kept]) > context + 1:
            break
    else:
        return None
    _write_rollout(
        dataset,
        renderer,
        layout,
        rollout,
        kept,
        f"sim recovery run {run} on run {base['run']} ({spec.name}, layout seed {base['layout_seed']})",
    )
    return {
        **base,
        "phase": 0,
        "num_frames": len(rollout.positions[kept]),
        "path_length": rollout.path_length,
        "recovery": {
            "run": run,
            "before_end": list(before_end) if before_end else None,
            "attempt": attempt,
            "start_pose": [float(v) for v in start],
            "veer": {
                "start_step": veer.start_step,
                "num_steps": veer.num_steps,
                "angular_speed": veer.angular_speed,
            },
        },
    }


def load_sidecar(root: str | Path) -> dict:
    """The ``sim_episodes.json`` written next to a generated dataset."""
    return json.loads((Path(root) / SIDECAR).read_text())
