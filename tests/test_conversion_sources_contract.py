"""Every data source implements :class:`dataset_conversion.sources.DataSource`, and the conversion
uses that interface only: it calls the optional members (``prepare``, ``predefined_splits``,
``output_fps``) on every source instead of probing for them with ``hasattr``/``getattr``."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
from pathlib import Path
from typing import Protocol

import pytest

import dataset_conversion
import dataset_conversion.sources as sources
from dataset_conversion.sources import (
    DataSource,
    LeRobotDatasetSource,
    RosBagSource,
    SourceDefaults,
    VintTrajectorySource,
)

PACKAGE_DIR = Path(dataset_conversion.__file__).parent
PROTOCOL_MEMBERS = {"kind", "prepare", "list_items", "predefined_splits", "load", "describe", "output_fps"}
# The public names of the single-module ``dataset_conversion.sources`` before it was split.
PUBLIC_NAMES = [
    "FORWARD_EPS_M",
    "SACSON_IMAGE_TOPIC",
    "SACSON_ODOM_TOPIC",
    "TRAJ_DATA_FILE",
    "VINT_SAMPLE_RATE_HZ",
    "FieldSpec",
    "Issue",
    "LeRobotDatasetSource",
    "RawEpisode",
    "RosBagSource",
    "SourceError",
    "SourceItem",
    "VintTrajectorySource",
    "check_poses",
    "decode_rgb",
    "first_non_finite",
    "fixed_grid_indices",
    "forward_segments",
    "quaternion_to_yaw",
    "read_rgb_file",
    "read_vint_data_splits",
    "zero_order_hold_samples",
]


def protocol_members() -> set[str]:
    return {n for n in vars(DataSource) if not n.startswith("_")} | set(DataSource.__annotations__)


def source_classes() -> list[type]:
    """Every ``*Source`` class defined in a module of ``dataset_conversion.sources`` (not the protocol)."""
    found = []
    for info in pkgutil.iter_modules(sources.__path__):
        module = importlib.import_module(f"{sources.__name__}.{info.name}")
        for name, obj in vars(module).items():
            if (
                inspect.isclass(obj)
                and obj.__module__ == module.__name__
                and name.endswith("Source")
                and Protocol not in obj.__mro__
            ):
                found.append(obj)
    return sorted(found, key=lambda cls: cls.__name__)


def instances() -> list:
    return [
        VintTrajectorySource("unused/root"),
        RosBagSource(paths=[]),
        LeRobotDatasetSource(repo_id="local/unused"),
    ]


def test_protocol_lists_every_member_and_documents_the_methods():
    assert protocol_members() == PROTOCOL_MEMBERS
    for name in PROTOCOL_MEMBERS - {"kind"}:
        member = vars(DataSource)[name]
        doc = (member.fget if isinstance(member, property) else member).__doc__
        assert doc and doc.strip(), f"DataSource.{name} has no docstring"
    assert isinstance(vars(DataSource)["output_fps"], property)


def test_all_three_sources_are_found():
    assert {cls.__name__ for cls in source_classes()} >= {
        "VintTrajectorySource",
        "RosBagSource",
        "LeRobotDatasetSource",
    }


@pytest.mark.parametrize("cls", source_classes(), ids=lambda cls: cls.__name__)
def test_source_class_has_every_protocol_member(cls):
    assert issubclass(cls, SourceDefaults), f"{cls.__name__} must derive from SourceDefaults"
    assert getattr(sources, cls.__name__) is cls, (
        f"{cls.__name__} is not re-exported from dataset_conversion.sources"
    )
    for name in PROTOCOL_MEMBERS:
        try:
            impl = inspect.getattr_static(cls, name)
        except AttributeError:
            pytest.fail(f"{cls.__name__} lacks DataSource.{name}")
        if name == "kind":
            assert isinstance(impl, str) and impl, f"{cls.__name__}.kind must default to a non-empty name"
        elif name == "output_fps":
            assert isinstance(impl, property), (
                f"{cls.__name__}.output_fps must be a property, as in DataSource"
            )
        else:
            want = list(inspect.signature(vars(DataSource)[name]).parameters)
            assert list(inspect.signature(impl).parameters) == want, (
                f"{cls.__name__}.{name} signature differs from DataSource"
            )


def test_source_kinds_are_distinct():
    kinds = [inspect.getattr_static(cls, "kind") for cls in source_classes()]
    assert len(set(kinds)) == len(kinds)


@pytest.mark.parametrize("source", instances(), ids=lambda s: type(s).__name__)
def test_source_instances_satisfy_the_runtime_protocol(source):
    assert isinstance(source, DataSource)
    assert source.describe()["kind"] == source.kind
    assert isinstance(source.output_fps, int)


def test_defaults_and_non_sources():
    from lerobot_safernav import schema

    defaults = SourceDefaults()
    assert defaults.prepare() is None
    assert defaults.predefined_splits() is None
    assert defaults.output_fps == schema.DEFAULT_FPS
    assert not isinstance(object(), DataSource)
    assert not isinstance(defaults, DataSource)  # no kind/list_items/load/describe of its own


def test_public_names_are_still_importable_from_the_package():
    missing = [name for name in PUBLIC_NAMES if not hasattr(sources, name)]
    assert not missing
    assert set(PUBLIC_NAMES) | {"DataSource", "SourceDefaults"} <= set(sources.__all__)
    assert all(hasattr(sources, name) for name in sources.__all__)


# ---- the conversion uses the interface only ---------------------------------------------------

_SOURCE_NAME = re.compile(r"source|src", re.IGNORECASE)


def probes_of_sources(text: str, filename: str = "<text>") -> list[str]:
    """``hasattr``/``getattr`` calls whose object names a source (``source``, ``self.source``, ``w["source"]``...)."""
    found = []
    for node in ast.walk(ast.parse(text, filename)):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("hasattr", "getattr")
            and node.args
            and _SOURCE_NAME.search(ast.unparse(node.args[0]))
        ):
            found.append(f"{filename}:{node.lineno}: {ast.unparse(node)}")
    return found


def package_files() -> list[Path]:
    files = sorted(PACKAGE_DIR.rglob("*.py"))
    assert PACKAGE_DIR / "convert.py" in files and PACKAGE_DIR / "sources" / "base.py" in files
    return files


def test_probe_detector_finds_probes():
    text = 'hasattr(source, "prepare")\ngetattr(w["source"], "output_fps", 4)\ngetattr(options, "x", 1)\nhasattr(self.src, "a")\n'
    assert len(probes_of_sources(text)) == 3


def test_no_module_probes_a_source_with_hasattr_or_getattr():
    found = [
        hit
        for path in package_files()
        for hit in probes_of_sources(path.read_text(), str(path.relative_to(PACKAGE_DIR)))
    ]
    assert not found, "call the DataSource member instead of probing for it:\n" + "\n".join(found)
    for path in package_files():
        assert "hasattr(source" not in path.read_text(), path


def test_conversion_uses_only_protocol_members_of_a_source():
    """Every ``source.<attr>`` the conversion modules read is part of DataSource."""
    used: dict[str, list[str]] = {}
    for path in package_files():
        if path.parent.name == "sources":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id == "source"
            ):
                used.setdefault(node.attr, []).append(f"{path.name}:{node.lineno}")
    assert {"prepare", "list_items", "predefined_splits", "load", "describe", "output_fps"} <= set(used)
    outside = {attr: where for attr, where in used.items() if attr not in PROTOCOL_MEMBERS}
    assert not outside, f"members used on a source that DataSource does not declare: {outside}"
