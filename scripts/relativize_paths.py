"""Rewrite the absolute paths that committed records under ``results/`` quote as paths relative to the
repository root, the form the study and benchmark reports now write (``benchmark_report.report_path``).

    .venv/bin/python scripts/relativize_paths.py [--check] [FILE ...]

Without files it rewrites every tracked ``.md``, ``.json``, ``.txt`` and ``.yaml`` file under ``results/``
in place (``--check``: change nothing, list what would change and exit 1 if anything would). The records
were made on a machine whose checkouts of this repository sat at ``/work/main``, ``/work/wt<N>``,
``/work/wt-<name>`` or ``/work/wt/<branch>``, with scratch folders beside them (``/work/<name>``). A path
inside such a checkout becomes relative to that checkout's root (``results/...``); any other path becomes
relative to a checkout at ``/work/main``, so a scratch folder reads ``../<name>/...``. Only the path
text changes: every other byte of a record, numbers included, stays as it is.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

from lerobot_safernav.sim.evaluation.benchmark_report import report_path

REPO = Path(__file__).resolve().parents[1]
SUFFIXES = (".md", ".json", ".txt", ".yaml")
# an absolute path of the machine, up to the characters that end a path in JSON, YAML and Markdown
ABSOLUTE = re.compile(r"(?<![\w.~/-])/(?:work|root|home|tmp)/[^\s\"'`,;)|\]]*")
# checkouts of this repository on that machine: a path inside one is relative to its root
CHECKOUT = re.compile(r"^/work/(?:main|wt\d+|wt-[\w.-]+|wt/[\w.-]+)(?=/|$)")
DEFAULT_ROOT = "/work/main"


def relative(path: str) -> str:
    """The repository-relative form of one absolute path quoted by a record."""
    checkout = CHECKOUT.match(path)
    return report_path(path, checkout.group(0) if checkout else DEFAULT_ROOT)


def relativize(text: str) -> str:
    """``text`` with every absolute machine path replaced by :func:`relative`."""
    return ABSOLUTE.sub(lambda match: relative(match.group(0)), text)


def tracked_records() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files", "results"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    return [REPO / name for name in listed if name.endswith(SUFFIXES)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", type=Path, help="default: the tracked records under results/")
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a file would change")
    args = parser.parse_args(argv)
    changed = []
    for path in args.files or tracked_records():
        text = path.read_text()
        new = relativize(text)
        if new != text:
            changed.append(path)
            if not args.check:
                path.write_text(new)
    for path in changed:
        print(f"{'would rewrite' if args.check else 'rewrote'} {path}")
    return 1 if args.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
