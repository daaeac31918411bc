"""The pre-commit hooks are valid and run what ``make test`` runs before the suite."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def test_pre_commit_config_is_valid_and_matches_make_test() -> None:
    config = REPO / ".pre-commit-config.yaml"
    exe = shutil.which("pre-commit", path=str(Path(sys.executable).parent))
    assert exe is not None, "pre-commit is a test dependency"
    subprocess.run([exe, "validate-config", str(config)], check=True, timeout=60)
    hooks = [h for repo in yaml.safe_load(config.read_text())["repos"] for h in repo["hooks"]]
    entries = {h["entry"].removeprefix(".venv/bin/") for h in hooks}
    make = (REPO / "Makefile").read_text(encoding="utf-8")
    recipe = make.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    tools = {
        re.sub(r"\s+(planner|sim|mavlink_bridge|dcaswarm|tests|benchmarks)\b.*", "", line)
        for line in (ln.strip().removeprefix("$(BIN)/") for ln in recipe.splitlines()[1:])
        if "pytest" not in line
    }
    assert tools == entries


# -- code-shape guards (issue 14): the findings stay fixed ------------------------------------
PACKAGES = ("planner", "sim", "mavlink_bridge", "dcaswarm")
#: Most statements-and-lines a function body may span (docstring excluded): "short enough to
#: read at once". The longest today are table-like (a message encoder, the gate's summary
#: checks); anything longer is split into named steps.
MAX_FUNCTION_BODY_LINES = 75
_CLOCKS = {"monotonic", "perf_counter", "time", "time_ns", "monotonic_ns"}
_TIMER_NAMES = re.compile(r"(^|_)(elapsed|took)(_s)?$")


def _functions(tree: ast.AST) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]


def _body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = fn.body
    if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    end = fn.end_lineno or fn.lineno
    return end - body[0].lineno + 1


def test_no_function_is_longer_than_a_screen() -> None:
    long = [
        f"{path.relative_to(REPO)}:{fn.lineno} {fn.name} ({_body_lines(fn)} lines)"
        for package in PACKAGES
        for path in sorted((REPO / package).glob("*.py"))
        for fn in _functions(ast.parse(path.read_text(encoding="utf-8")))
        if _body_lines(fn) > MAX_FUNCTION_BODY_LINES
    ]
    assert not long, long


def _reads_the_clock(node: ast.AST) -> bool:
    for sub in ast.walk(node):
        if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Attribute):
            if sub.func.attr in _CLOCKS and getattr(sub.func.value, "id", "") == "time":
                return True
        name = sub.id if isinstance(sub, ast.Name) else getattr(sub, "attr", None)
        if isinstance(sub, ast.Name | ast.Attribute) and name and _TIMER_NAMES.search(name):
            return True
    return False


def _upper_time_bounds(tree: ast.AST) -> list[int]:
    """Lines of ``assert`` statements bounding a wall-clock reading from above."""
    lines = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Assert):
            continue
        for cmp in (c for c in ast.walk(node.test) if isinstance(c, ast.Compare)):
            operands = [cmp.left, *cmp.comparators]
            for op, left, right in zip(cmp.ops, operands[:-1], operands[1:], strict=True):
                bounded = (isinstance(op, ast.Lt | ast.LtE) and _reads_the_clock(left)) or (
                    isinstance(op, ast.Gt | ast.GtE) and _reads_the_clock(right)
                )
                if bounded:
                    lines.append(node.lineno)
    return lines


def test_the_suite_has_no_wall_clock_upper_bounds() -> None:
    """Protocol timing is asserted on a virtual clock (test_*_clock.py); real-time tests
    assert outcomes only, never "it took less than X seconds" (a 2-core CI running several
    flights at once makes such bounds flaky)."""
    here = Path(__file__).resolve()
    found = [
        f"{path.name}:{line}"
        for path in sorted((REPO / "tests").glob("test_*.py"))
        if path != here and not path.name.endswith("_clock.py")
        for line in _upper_time_bounds(ast.parse(path.read_text(encoding="utf-8")))
    ]
    assert not found, found


def test_the_guards_catch_what_they_guard() -> None:
    bad = ast.parse(
        "t0 = time.monotonic()\nassert time.monotonic() - t0 < 2.0\n"
        "assert 1.0 <= elapsed < 2.0\nassert r.elapsed_s < 20\nassert 10 > took\n"
        "assert r.elapsed_s >= 2.0\nassert count < 3\n"
    )
    assert _upper_time_bounds(bad) == [2, 3, 4, 5]
    fn = ast.parse("def f():\n    '''doc'''\n" + "    x = 1\n" * 80)
    assert _body_lines(_functions(fn)[0]) == 80
