"""Docstrings and comments of the package say what the code does: no measured numbers, no history.

Measurements (speeds, ratios, timings, loss values, goal counts) belong in ``bench/``, ``results/`` or
the README's Results with the command that made them, where they can be re-measured; a docstring
points there without the number. Each docstring (``ast``) and comment (``tokenize``) of
``lerobot_safernav/`` and ``dataset_conversion/`` is matched against the patterns below.
"""

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("lerobot_safernav", "dataset_conversion")

# Each pattern names what it catches; matched case-insensitively.
PATTERNS = {
    "speed ratio": r"\b\d+(\.\d+)?x (faster|slower|fewer|more|less|smaller|larger|quicker)\b|~\s?\d+(\.\d+)?x\b",
    "milliseconds": r"\b\d+(\.\d+)? ?ms\b",
    "rate": r"\bs/step\b|\bsteps/s\b|\bframes/s\b|\bit/s\b|\b\d+(\.\d+)? ?s (per|a) (step|frame|batch)\b",
    "percentage of": r"\b\d+(\.\d+)? ?% of\b",
    "minutes": r"\bmin on\b|\b\d+ ?min\b",
    # "measured (in|on|...)" reports a result; the dataset's "measured spacing" is what the code computes
    "measured": r"\bmeasured (in|on|by|with|at|here)\b|\bas measured\b|\bwe measured\b",
    "machine size": r"\b\d+-core\b|\b\d+ (cpu )?cores\b",
    "loss value": r"\bloss\w*\b[^.;]{0,30}?\b(of|at|to|from|is|was) ~?\d",
    "goal count": r"\b\d+/\d+ (goals|runs|trials)\b|\(\d+/\d+\)|\bG[1-4] \d+/\d+",
    "history": r"\bbefore this change\b|\bthe previous (backbone|version|default|commit|code|release)\b"
    r"|\bused to be\b|\bno longer\b|\bformerly\b|\bwas tried\b|\bleft [\w ,]{1,40} where (it was|they were)\b",
}
COMPILED = {name: re.compile(pattern, re.IGNORECASE) for name, pattern in PATTERNS.items()}

# (file, pattern name, text the match lies in) -> why the text is not a measurement. Keep it short:
# an entry is for wording that cannot say what it says without the matched words.
ALLOWED = {
    # G1's threshold is the study's definition of the gate (its pass mark), not a result.
    ("lerobot_safernav/sim/evaluation/study_report.py", "percentage of", ">= 90 % of goals"),
    # the markers' sideways offset is a drawing constant of the plot.
    ("lerobot_safernav/sim/evaluation/benchmark_report.py", "percentage of", "2.5 % of the axis"),
    # the odometry's timestamp offset is what the simulated bag writes, not a timing.
    ("lerobot_safernav/testing/synthetic.py", "milliseconds", "10 ms after each frame"),
}


def texts(source: str) -> list[tuple[int, str]]:
    """(line, text) of every docstring and comment of a module's source."""
    found = []
    # every string statement: module, class and function docstrings, and the attribute docstrings
    # under dataclass fields (which document most settings here)
    for node in ast.walk(ast.parse(source)):
        is_string = isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
        if is_string and isinstance(node.value.value, str):
            found.append((node.lineno, node.value.value))
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            found.append((token.start[0], token.string))
    return found


def findings(relpath: str, source: str) -> list[str]:
    """One 'file:line: pattern: excerpt' per disallowed match in the source's docstrings and comments."""
    out = []
    for lineno, text in texts(source):
        flat = " ".join(text.split())  # a phrase may be broken across docstring lines
        for name, regex in COMPILED.items():
            for match in regex.finditer(flat):
                excerpt = flat[max(0, match.start() - 40) : match.end() + 40]
                if any(f == relpath and n == name and a in flat for f, n, a in ALLOWED):
                    continue
                line = lineno + text[: text.find(match.group(0).split()[0])].count("\n")
                out.append(f"{relpath}:{line}: {name}: ...{excerpt}...")
    return out


def package_files() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (REPO / package).rglob("*.py"))


@pytest.mark.parametrize(
    ("snippet", "name"),
    [
        ('"""A step 1.4x faster on a 2-core CPU."""', "speed ratio"),
        ('"""A step 1.4x faster on a 2-core CPU."""', "machine size"),
        ("x = 1  # 62.7 ms per step\n", "milliseconds"),
        ('def f():\n    """Trains at 0.44 s/step."""\n', "rate"),
        ('class A:\n    """Reaches 95 % of goals."""\n', "percentage of"),
        ('"""29 min on the VM."""', "minutes"),
        ('"""Measured in bench/bench_x.py."""', "measured"),
        ('"""1,000 such steps left loss_dist and G2 where they were."""', "history"),
        ('"""Its loss_dist fell to 3.1."""', "loss value"),
        ('"""That gave step 3,500 (10/10)."""', "goal count"),
        ("# at waypoint 2 it fails (G1 5/10)\n", "goal count"),
    ],
)
def test_scanner_flags_each_kind_of_measurement(snippet, name):
    assert any(f": {name}: " in line for line in findings("m.py", snippet))


def test_scanner_passes_a_docstring_that_points_to_a_benchmark_and_names_the_line():
    clean = '"""ONNX Runtime encoders, a faster step on CPU (``bench/bench_deploy.py``)."""\n'
    assert findings("m.py", clean) == []
    source = 'x = 1\n\n\ndef f():\n    """What f does.\n\n    It ran 3x faster."""\n'
    assert findings("m.py", source) == ["m.py:7: speed ratio: ...What f does. It ran 3x faster...."]


def test_allow_list_entries_still_match_their_files():
    # an entry whose text is gone would silently allow the next such sentence
    for relpath, name, allowed in ALLOWED:
        flat = " ".join(" ".join(t.split()) for _, t in texts((REPO / relpath).read_text()))
        assert allowed in flat and COMPILED[name].search(allowed), (relpath, name, allowed)


def test_package_docstrings_and_comments_hold_no_measurements_or_history():
    problems = []
    for path in package_files():
        problems += findings(path.relative_to(REPO).as_posix(), path.read_text())
    assert not problems, "docstrings/comments with a measurement or history:\n" + "\n".join(problems)
