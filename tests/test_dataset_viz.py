"""lerobot-dataset-viz with the real rerun-sdk (the project's `viz` extra): a SAFER-Nav dataset's RGB
frames and traversability masks end up in the saved .rrd recording."""

import collections
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from lerobot_safernav import schema

rr = pytest.importorskip("rerun", reason="rerun-sdk not installed (pip install -e '.[viz]')")

REPO_ID = "local/safernav_viz"


def load_recording(path):
    """The .rrd as a rerun Recording (``rerun.recording`` from 0.32, ``rerun.dataframe`` before)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # 0.32+ prefers rerun.experimental.RrdReader
        loader = getattr(getattr(rr, "recording", None), "load_recording", None)
        if loader is None:
            import rerun.dataframe

            loader = rerun.dataframe.load_recording
        return loader(str(path))


@pytest.mark.slow  # launches lerobot-dataset-viz
def test_lerobot_dataset_viz_records_rgb_and_mask(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_safernav.sim.datagen import generate_dataset

    root = tmp_path / "dataset"
    generate_dataset(
        root,
        REPO_ID,
        num_episodes=1,
        obstacles=True,
        layout_kwargs={"length_range": (4.0, 5.0)},
        min_frames=10,
        progress=False,
    )
    frames = LeRobotDatasetMetadata(REPO_ID, root=root).total_frames
    out = tmp_path / "viz"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-dataset-viz"),
            "--repo-id",
            REPO_ID,
            "--root",
            str(root),
            "--episode-index",
            "0",
            "--save",
            "1",
            "--output-dir",
            str(out),
            "--num-workers",
            "0",
            "--batch-size",
            "32",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    rrd = out / "local_safernav_viz_episode_0.rrd"
    assert rrd.stat().st_size > 0

    recording = load_recording(rrd)
    columns = {(str(c.entity_path), c.component) for c in recording.schema().component_columns()}
    for key in (schema.IMAGE_KEY, schema.MASK_KEY):
        assert (f"/{key}", "Image:buffer") in columns, sorted(columns)

    if not hasattr(recording, "chunks"):  # rerun < 0.32: the entity paths above are all we check
        return
    logged = collections.Counter()
    mask_values = set()
    for chunk in recording.chunks():
        if chunk.is_static or str(chunk.entity_path) not in (f"/{schema.IMAGE_KEY}", f"/{schema.MASK_KEY}"):
            continue
        buffers = [b for b in chunk.to_record_batch().column("Image:buffer").to_pylist() if b is not None]
        logged[str(chunk.entity_path)] += len(buffers)
        if str(chunk.entity_path) == f"/{schema.MASK_KEY}":
            for buffer in buffers:
                pixels = np.asarray(buffer[0] if isinstance(buffer[0], list) else buffer, dtype=np.uint8)
                assert pixels.size == schema.DEFAULT_STORED_SIZE[0] * schema.DEFAULT_STORED_SIZE[1] * 3
                mask_values |= set(np.unique(pixels).tolist())
    assert logged == {f"/{schema.IMAGE_KEY}": frames, f"/{schema.MASK_KEY}": frames}  # every frame, both keys
    assert mask_values == {0, 255}  # the binary mask (255 = floor), not a blank or an RGB frame
