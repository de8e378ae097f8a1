"""Pictures for eyeballing the simulator: an image strip (RGB | mask | depth per pose) and
top-down maps of layouts with their route and boxes. Uses matplotlib (not needed by the core).

    python -m lerobot_safernav.sim.preview --strip /tmp/sim_strip.png --maps /tmp/sim_maps.png
"""

from __future__ import annotations

import argparse

import numpy as np

from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.geometry import point_at_arclength, rect_corners
from lerobot_safernav.sim.world.layouts import Layout, cy_layout, te_layout
from lerobot_safernav.sim.world.render import Frame, Renderer
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_ROBOT, KIND_WALL


def depth_to_image(depth: np.ndarray, max_range: float = 8.0) -> np.ndarray:
    """Depth [m] -> uint8 grey (near = bright), sky black."""
    finite = np.isfinite(depth)
    value = np.where(finite, 1.0 - np.clip(depth / max_range, 0, 1), 0.0)
    return np.repeat((value * 255).astype(np.uint8)[..., None], 3, axis=-1)


def frame_row(frame: Frame, scale: int = 3) -> np.ndarray:
    """RGB | mask | depth side by side, upscaled by pixel repetition."""
    mask = np.repeat((frame.traversable * 255).astype(np.uint8)[..., None], 3, axis=-1)
    gap = np.full((frame.rgb.shape[0], 2, 3), 255, np.uint8)
    row = np.concatenate([frame.rgb, gap, mask, gap, depth_to_image(frame.depth)], axis=1)
    return row.repeat(scale, axis=0).repeat(scale, axis=1)


def pose_on_route(layout: Layout, arc: float, lateral: float = 0.0, yaw_offset: float = 0.0) -> np.ndarray:
    point, heading = point_at_arclength(layout.route, arc)
    normal = np.array([-np.sin(heading), np.cos(heading)])
    xy = point + lateral * normal
    return np.array([xy[0], xy[1], heading + yaw_offset])


def save_strip(path: str, seed: int = 0, height: int = 64, width: int = 85) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    te, cy = te_layout(seed), cy_layout(seed + 1)
    cy_dyn = cy_layout(seed + 2, obstacles=False, dynamic="front_approach")
    cases = [
        ("TE start, robomaster", te, "robomaster", pose_on_route(te, 0.0)),
        ("TE boxes ahead, robomaster", te, "robomaster", pose_on_route(te, 3.0)),
        ("TE doorway, turtlebot4", te, "turtlebot4", pose_on_route(te, 12.8)),
        ("CY boxes, robomaster", cy, "robomaster", pose_on_route(cy, 5.0, 0.2)),
        ("CY boxes, turtlebot4", cy, "turtlebot4", pose_on_route(cy, 9.0, -0.2, 0.2)),
        ("CY boxes, locobot 170 fisheye", cy, "locobot", pose_on_route(cy, 5.0)),
        ("CY front-approach robot, robomaster", cy_dyn, "robomaster", pose_on_route(cy_dyn, 13.0)),
    ]
    fig, axes = plt.subplots(len(cases), 1, figsize=(8, 2.2 * len(cases)))
    for ax, (title, layout, robot, pose) in zip(axes, cases):
        if layout.dynamic is not None:
            layout.dynamic.reset(layout.world)
            layout.world.set_box_pose(
                layout.dynamic.object_id, pose_on_route(layout, 15.0)[:2], layout.dynamic.yaw
            )
        frame = Renderer(get_robot(robot).camera, height, width).render(layout.world, pose)
        ax.imshow(frame_row(frame))
        ax.set_title(f"{title}  (RGB | mask | depth)", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_layout(ax, layout: Layout, path: np.ndarray | None = None) -> None:
    """Top-down drawing of a layout: walls grey, boxes red, robots blue, route dashed, start/goal."""
    from matplotlib.patches import Polygon

    colors = {KIND_WALL: "0.4", KIND_BOX: "tab:red", KIND_ROBOT: "tab:blue"}
    for box in layout.world.boxes:
        corners = rect_corners(box.center, box.half_size, np.array([box.yaw]))[0]
        ax.add_patch(Polygon(corners, closed=True, color=colors.get(box.kind, "k"), lw=0))
    ax.plot(layout.route[:, 0], layout.route[:, 1], "k--", lw=0.8, label="route")
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], "g-", lw=1.0, label="expert")
    ax.plot(*layout.start_pose[:2], "go", ms=5)
    ax.plot(*layout.goal, "m*", ms=10)
    ax.set_aspect("equal")
    ax.set_title(
        f"{layout.name}: {layout.route_length:.1f} m, {layout.width:.2f} m wide, {len(layout.obstacle_ids)} boxes",
        fontsize=9,
    )


def save_maps(path: str, seed: int = 0, with_expert: bool = True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layouts = [te_layout(seed), cy_layout(seed + 1)]
    fig, axes = plt.subplots(1, 2, figsize=(12, 7))
    for ax, layout in zip(axes, layouts):
        trajectory = None
        if with_expert:
            from lerobot_safernav.sim.world.expert import run_expert

            trajectory = run_expert(
                layout, "robomaster", rng=np.random.default_rng(seed), render=False
            ).positions
        draw_layout(ax, layout, trajectory)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--strip", default="/tmp/sim_strip.png")
    parser.add_argument("--maps", default="/tmp/sim_maps.png")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-expert", action="store_true", help="maps without the expert trajectory")
    args = parser.parse_args(argv)
    save_strip(args.strip, args.seed)
    save_maps(args.maps, args.seed, with_expert=not args.no_expert)
    print(f"wrote {args.strip} and {args.maps}")


if __name__ == "__main__":
    main()
