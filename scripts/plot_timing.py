"""Plot the step times of ``safernav-replay --realtime`` runs side by side.

    .venv/bin/python scripts/plot_timing.py OUT.png RUN_DIR[=LABEL] ...

Each RUN_DIR holds the ``timing.json`` the replay wrote; the plot shows every stepped frame's compute
time against its frame index (decisions as dots), the camera period and the step budget.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv: list[str]) -> None:
    if len(argv) < 2:
        raise SystemExit(__doc__)
    out, runs = Path(argv[0]), argv[1:]
    fig, ax = plt.subplots(figsize=(13, 4))
    summary = None
    for run in runs:
        folder, _, label = run.partition("=")
        timing = json.loads((Path(folder) / "timing.json").read_text())
        summary, steps = timing["summary"], timing["steps"]
        decisions = [s for s in steps if s["decision"]]
        ax.plot(
            [s["frame"] for s in decisions],
            [s["compute_ms"] for s in decisions],
            "o-",
            ms=3,
            lw=0.8,
            label=f"{label or folder}: {summary['frames_dropped']} of {summary['frames_offered']} frames dropped",
        )
    ax.axhline(
        1000 / summary["camera_fps"],
        color="0.5",
        ls=":",
        label=f"camera period ({summary['camera_fps']:.0f} Hz)",
    )
    ax.axhline(
        summary["max_step_ms"], color="r", ls="--", label=f"step budget ({summary['max_step_ms']:.0f} ms)"
    )
    ax.set(xlabel="camera frame", ylabel="decision step compute (ms)", yscale="log")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
