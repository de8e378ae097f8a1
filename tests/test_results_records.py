"""``results/`` holds records: its README names every record script and the module paths they import
that no longer exist, and no committed report quotes an absolute path of the machine it ran on."""

import ast
import importlib.util
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location("relativize_paths", REPO / "scripts" / "relativize_paths.py")
relativize_paths = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(relativize_paths)


def record_scripts() -> list[str]:
    listed = subprocess.run(
        ["git", "ls-files", "results"], cwd=REPO, capture_output=True, text=True, check=True
    )
    return [name for name in listed.stdout.split() if name.endswith(".py")]


def missing_package_imports(script: Path) -> set[str]:
    """The ``lerobot_safernav`` / ``dataset_conversion`` module paths ``script`` imports that do not exist."""
    missing = set()
    for node in ast.walk(ast.parse(script.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        elif isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        else:
            continue
        for module in modules:
            first_party = module.split(".")[0] in ("lerobot_safernav", "dataset_conversion")
            if first_party and importlib.util.find_spec(module) is None:
                missing.add(module)
    return missing


def test_relativize_makes_checkout_paths_repository_relative_and_scratch_paths_siblings():
    text = (
        '"path": "/work/sw/study_ee/work/nomad/run/checkpoints/003500/pretrained_model",\n'
        "  vint_checkpoint: /work/wt40/results/sim_study/backbone_from_scratch/pretrained_model_003500\n"
        "run from `/work/tw20` at 0.44 s/step; gnm_checkpoint: /work/main/results/x (10/10)\n"
    )
    assert relativize_paths.relativize(text) == (
        '"path": "../sw/study_ee/work/nomad/run/checkpoints/003500/pretrained_model",\n'
        "  vint_checkpoint: results/sim_study/backbone_from_scratch/pretrained_model_003500\n"
        "run from `../tw20` at 0.44 s/step; gnm_checkpoint: results/x (10/10)\n"
    )
    relative = "results/sim_study/tables.md and ../sw/study_ee/out stay"
    assert relativize_paths.relativize(relative) == relative


def test_committed_records_quote_no_absolute_machine_path():
    quoted = []
    for path in relativize_paths.tracked_records():
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            quoted += [
                f"{path.relative_to(REPO)}:{lineno}: {m}" for m in relativize_paths.ABSOLUTE.findall(line)
            ]
    assert not quoted, "absolute paths (scripts/relativize_paths.py rewrites them):\n" + "\n".join(quoted)


def readme_rows() -> dict[str, str]:
    """results/README.md's record-script table: each script (path under results/) -> its row. A row's
    first cell names scripts of one folder: the first with its folder, the others by file name."""
    rows = {}
    for line in (REPO / "results" / "README.md").read_text().splitlines():
        if line.startswith("| `"):
            names = re.findall(r"`([^`]+\.py)`", line.split("|")[1])
            folder = names[0].rsplit("/", 1)[0]
            rows.update({f"{folder}/{n.rsplit('/', 1)[-1]}": line for n in names})
    return rows


def test_results_readme_names_every_record_script_and_each_missing_module_it_imports():
    rows = readme_rows()
    scripts = [name.removeprefix("results/") for name in record_scripts()]
    assert sorted(rows) == sorted(scripts)
    for name in scripts:
        missing = missing_package_imports(REPO / "results" / name)
        if missing:
            assert "no longer exist" in rows[name] and all(f"`{m}`" in rows[name] for m in missing), (
                name,
                missing,
            )
        else:
            assert "no longer exist" not in rows[name], f"{name} imports only existing module paths"
