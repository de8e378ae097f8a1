"""What the bench scripts share: the timing helper and the ``--tiny`` option (they run as scripts:
``bench/`` is on their path)."""

from __future__ import annotations

import statistics
import time


def median_seconds(fn, repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def parse_args_with_tiny(parser, tiny: dict, argv=None):
    """``parser``'s arguments with a ``--tiny`` flag added: with it, ``tiny``'s values become the defaults
    (options given explicitly still win). A tiny run goes through every part of a script at the
    smallest sizes, so the test suite (``tests/test_bench_scripts.py``) sees a script break; its numbers
    measure nothing."""
    parser.add_argument(
        "--tiny", action="store_true", help=f"smallest sizes ({tiny}): checks that it runs, measures nothing"
    )
    if parser.parse_known_args(argv)[0].tiny:
        parser.set_defaults(**tiny)
    return parser.parse_args(argv)
