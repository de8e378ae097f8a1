"""One clear error line instead of a Python traceback for the expected errors of the console scripts.

``safernav-convert``, ``safernav-import-vint``, ``safernav-sim``, ``safernav-replay``,
``safernav-topomap`` and ``safernav-distill-segmenter`` decorate their ``main(argv=None)`` with :func:`cli_main`. An expected error - a
missing or existing file, a bad option value, mismatched staging or checkpoint, a model not in the
cache: ``OSError`` and
``ValueError`` and their subclasses, plus what a script adds - is printed as one line on stderr,
``<prog>: error: <what, which file or key, what to do>``, and the script exits with status 2 (as
argparse does for a bad command line). A traceback is for bugs: ``--debug``, anywhere on the
command line, lets the error propagate with its full traceback instead. Any other exception
propagates as usual.

The messages themselves come from the code that raises them; a multi-line message (a list of
checkpoint keys, of skipped inputs) is shortened to its first line, and a script can give a
one-line summary of its own for an error type (``summaries``).
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any

DEBUG_FLAG = "--debug"
DEBUG_HELP = "on an error, show the Python traceback instead of the one-line message"
USER_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError)
ERROR_EXIT_CODE = 2

Summaries = Mapping[type[BaseException], Callable[[BaseException], str]]


def add_debug_flag(parser) -> None:
    """List ``--debug`` in the script's ``--help`` (:func:`cli_main` reads it wherever it appears)."""
    parser.add_argument(DEBUG_FLAG, action="store_true", help=DEBUG_HELP)


def one_line(err: BaseException, summaries: Summaries | None = None) -> str:
    """The error as one line: a script's summary for its type, else the message's first line (noting
    how many lines ``--debug`` would show besides it)."""
    for kind, summary in (summaries or {}).items():
        if isinstance(err, kind):
            return summary(err)
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    if not lines:
        return type(err).__name__
    if (
        type(err).__name__ == "HFValidationError"
    ):  # huggingface_hub's answer to a local path that does not exist
        return f"{lines[0]} - and it is no existing local folder either: check the path"
    extra = len(lines) - 1
    more = f" ({extra} more line{'s' if extra > 1 else ''} with {DEBUG_FLAG})" if extra else ""
    return lines[0] + more


def run_cli(
    main_fn: Callable[[list[str]], Any],
    argv: Sequence[str] | None,
    *,
    prog: str,
    expected: tuple[type[BaseException], ...] = (),
    summaries: Summaries | None = None,
) -> Any:
    """Run ``main_fn(argv without --debug)``; print an expected error as one line and exit 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = DEBUG_FLAG in args
    args = [a for a in args if a != DEBUG_FLAG]
    if debug:
        return main_fn(args)
    try:
        return main_fn(args)
    except USER_ERRORS + tuple(expected) as err:
        _fail(prog, one_line(err, summaries))
    except SystemExit as stop:  # SystemExit("message"): a script's own one-line error
        if isinstance(stop.code, str):
            _fail(prog, stop.code)
        raise


def _fail(prog: str, message: str) -> None:
    print(f"{prog}: error: {message} [{DEBUG_FLAG} shows the traceback]", file=sys.stderr)
    raise SystemExit(ERROR_EXIT_CODE) from None


def cli_main(
    prog: str, *, expected: tuple[type[BaseException], ...] = (), summaries: Summaries | None = None
):
    """Decorator for a console script's ``main(argv)``: see the module docstring."""

    def decorate(main_fn):
        @functools.wraps(main_fn)
        def main(argv: Sequence[str] | None = None):
            return run_cli(main_fn, argv, prog=prog, expected=expected, summaries=summaries)

        return main

    return decorate
