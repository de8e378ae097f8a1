"""Package structure: no two modules import each other, and the planner's named error."""

import ast
from pathlib import Path

import numpy as np
import pytest

from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.expert import ReplanningTracker
from lerobot_safernav.sim.world.planning import NoPathError, clearance_map, inflation_radius, plan_path
from lerobot_safernav.sim.world.scene import KIND_BOX, KIND_WALL, Appearance, World

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / "lerobot_safernav"


def module_names(root: Path = PACKAGE_ROOT) -> dict[str, Path]:
    """Dotted module name -> file for every module under ``root`` (packages named by their ``__init__``)."""
    names = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _known(name: str, modules: dict[str, Path]) -> str | None:
    """``name`` or its longest prefix that is one of ``modules`` (``a.b.attr`` -> ``a.b``)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def imported_modules(module: str, modules: dict[str, Path]) -> set[str]:
    """The package modules ``module`` names in any import statement, at top level or inside a
    function or class (``from pkg import sub`` counts as importing ``pkg.sub`` when that is a module)."""
    path = modules[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets.update(_known(alias.name, modules) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                full = f"{base}.{alias.name}"
                targets.add(full if full in modules else _known(base, modules))
    targets.discard(None)
    targets.discard(module)
    return targets


def test_no_two_modules_import_each_other():
    modules = module_names()
    assert "lerobot_safernav.sim.world.planning" in modules and "lerobot_safernav.sim.world" in modules
    graph = {name: imported_modules(name, modules) for name in modules}
    mutual = sorted(
        {tuple(sorted((a, b))) for a, targets in graph.items() for b in targets if a in graph.get(b, ())}
    )
    assert not mutual, "modules importing each other: " + "; ".join(f"{a} <-> {b}" for a, b in mutual)


def test_import_scanner_sees_function_level_and_relative_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from ..a import f\nimport pkg.sub\n")
    modules = module_names(pkg)
    assert imported_modules("pkg.a", modules) == {"pkg.sub.b"}
    assert imported_modules("pkg.sub.b", modules) == {"pkg.a", "pkg.sub"}


def closed_corridor() -> World:
    """A 1.5 m wide corridor from x = 0 to 6 m along +x, closed at both ends."""
    wall = Appearance((0.8, 0.8, 0.8))
    world = World(Appearance((0.5, 0.5, 0.5)))
    for y in (-0.8, 0.8):
        world.add_box((3.0, y), (3.2, 0.05), 0.0, 2.5, kind=KIND_WALL, appearance=wall)
    for x in (-0.15, 6.15):
        world.add_box((x, 0.0), (0.05, 0.85), 0.0, 2.5, kind=KIND_WALL, appearance=wall)
    return world


START, GOAL = np.array([0.5, 0.0]), np.array([5.5, 0.0])


def test_plan_path_raises_no_path_error_for_a_blocked_corridor():
    world = closed_corridor()
    assert len(plan_path(world, START, GOAL)) > 0
    # a box across the corridor's whole width halfway
    world.add_box((3.0, 0.0), (0.2, 0.8), 0.0, 0.5, kind=KIND_BOX, appearance=Appearance((0.9, 0.1, 0.1)))
    with pytest.raises(NoPathError, match="no collision-free path"):
        plan_path(world, START, GOAL)
    assert issubclass(NoPathError, RuntimeError)


def test_replanning_tracker_waits_while_the_moving_box_blocks_the_way():
    world = closed_corridor()
    box_id = world.add_box(
        (3.0, 0.0), (0.2, 0.8), 0.0, 0.5, kind=KIND_BOX, appearance=Appearance((0.9, 0.1, 0.1))
    )
    spec = get_robot("robomaster")
    planner = ReplanningTracker(
        clearance_map(world, ignore_ids=[box_id]), START, GOAL, spec, inflation_radius(spec)
    )
    pose = np.array([0.4, 0.0, 0.0])
    first = planner.tracker
    planner.observe(world.box(box_id), pose[:2])  # 2.6 m away: not near enough to re-plan
    assert planner.tracker is first and not planner.waiting and planner.command(pose)[0] > 0
    pose[0] = 1.5
    planner.observe(world.box(box_id), pose[:2])  # near, across the corridor: wait
    assert planner.waiting and planner.command(pose) == (0.0, 0.0)
    world.set_box_pose(box_id, (3.0, -0.45), np.pi / 2)  # turned along the wall: the way is free again
    planner.observe(world.box(box_id), pose[:2])
    assert not planner.waiting and planner.tracker is not first and planner.command(pose)[0] > 0
    replanned = planner.tracker
    world.set_box_pose(box_id, (3.05, -0.45), np.pi / 2)  # moved 5 cm (< 10 cm): keep the plan
    planner.observe(world.box(box_id), pose[:2])
    assert planner.tracker is replanned
