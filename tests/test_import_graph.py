"""The package's import graph: no cycle anywhere, counting package ``__init__`` files, and what
``import lerobot_safernav`` loads (the policy types and the env config, no simulator, no fixtures).

The graph has a node per module of the shipped packages (a package is its ``__init__``) and an edge
A -> B when an import statement of A, at top level or inside a function, makes B run:

* the module it names (``from pkg import sub`` names ``pkg.sub`` when that is a module),
* and every package above that module, except the packages above A itself, which have started
  before A runs; a package above A counts only when A reads a name its ``__init__`` defines
  (``from pkg import name``), since that name may not exist yet while the ``__init__`` runs.
"""

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("lerobot_safernav", "dataset_conversion", "lerobot_policy_safernav")


def module_names(root: Path = ROOT, packages=PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file for every module of ``packages`` under ``root``."""
    names = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names[".".join(parts)] = path
    return names


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def _module_of(name: str, modules) -> str | None:
    """``name`` or its longest prefix that is a module (``a.b.attr`` -> ``a.b``)."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        if ".".join(parts[:end]) in modules:
            return ".".join(parts[:end])
    return None


def import_edges(module: str, modules: dict[str, Path], top_level_only: bool = False) -> set[str]:
    """The modules an import statement of ``module`` makes run (see the module docstring)."""
    path = modules[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    own_ancestors = set(_ancestors(module)) | ({module} if path.name == "__init__.py" else set())
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = tree.body if top_level_only else ast.walk(tree)
    edges: set[str] = set()

    def reach(target: str) -> None:
        if target not in own_ancestors:
            edges.add(target)
        edges.update(p for p in _ancestors(target) if p not in own_ancestors)

    for node in nodes:
        if isinstance(node, ast.Import):
            for alias in node.names:
                if (target := _module_of(alias.name, modules)) is not None:
                    reach(target)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(
                    parts[: len(parts) - (node.level - 1)] + ([node.module] if node.module else [])
                )
            else:
                base = node.module
            if _module_of(base, modules) is None:
                continue
            for alias in node.names:
                full = f"{base}.{alias.name}"
                if full in modules:
                    reach(full)
                else:  # a name defined in module ``base``
                    target = _module_of(base, modules)
                    reach(target)
                    if target in own_ancestors:
                        edges.add(target)
    edges.discard(module)
    return edges


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)) is not None:
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)) is not None:
            return found
    return None


def test_the_import_graph_has_no_cycle():
    modules = module_names()
    assert "lerobot_safernav.policies.safernav.modeling_safernav" in modules
    graph = {name: import_edges(name, modules) for name in modules}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_scanner_sees_cycles_through_init_files_and_function_level_imports(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from pkg.sub import b\n")
    (pkg / "a.py").write_text("def f():\n    from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from ..a import f\nimport pkg.sub\n")
    (pkg / "c.py").write_text("from pkg import VERSION\n")
    modules = module_names(tmp_path, ("pkg",))
    assert import_edges("pkg.a", modules) == {"pkg.sub.b", "pkg.sub"}
    assert import_edges("pkg.sub.b", modules) == {"pkg.a"}  # pkg, pkg.sub: started before b runs
    assert import_edges("pkg.c", modules) == {"pkg"}  # a name of pkg's __init__
    assert import_edges("pkg", modules) == {"pkg.sub", "pkg.sub.b"}
    graph = {name: import_edges(name, modules) for name in modules}
    assert set(find_cycle(graph)) == {"pkg.a", "pkg.sub.b"}
    (pkg / "a.py").write_text("")
    graph = {name: import_edges(name, modules) for name in modules}
    assert find_cycle(graph) is None
    (pkg / "sub" / "b.py").write_text("import pkg.c\n")  # pkg -> pkg.sub.b -> pkg.c -> pkg
    graph = {name: import_edges(name, modules) for name in modules}
    assert set(find_cycle(graph)) == {"pkg", "pkg.sub.b", "pkg.c"}


def test_no_module_of_the_package_imports_the_testing_fixtures():
    """``lerobot_safernav.testing`` is for tests, benchmarks and the two demo commands of
    ``safernav-convert``, which import it when run; nothing else in the package imports it."""
    modules = module_names()
    testing = "lerobot_safernav.testing"
    importers = {
        name
        for name in modules
        if not (name == testing or name.startswith(testing + "."))
        and any(t == testing or t.startswith(testing + ".") for t in import_edges(name, modules))
    }
    assert importers == {"dataset_conversion.cli"}
    top_level = {
        t
        for t in import_edges("dataset_conversion.cli", modules, top_level_only=True)
        if t.startswith(testing)
    }
    assert not top_level


def test_importing_the_package_loads_no_simulator_and_no_fixtures():
    code = (
        "import sys, lerobot_safernav; "
        "print('\\n'.join(sorted(m for m in sys.modules if m.startswith(('lerobot_safernav', 'dataset_conversion')))))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    loaded = out.stdout.split()
    assert "lerobot_safernav.envs.configs" in loaded  # --env.type=safernav_corridor is registered
    assert "lerobot_safernav.policies.registry" in loaded  # and every policy type
    unwanted = [
        m
        for m in loaded
        if m.startswith(("lerobot_safernav.sim", "lerobot_safernav.testing", "lerobot_safernav.deploy"))
        or m.startswith("dataset_conversion")
    ]
    assert not unwanted, unwanted
