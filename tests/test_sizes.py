"""No module over 500 lines and no function over 60 lines in ``src/`` (issue 24), as a ratchet.

The code that was over a limit when this test was written is listed in :data:`DEBT` with its size
then. The test fails when new code crosses a limit, when listed code grows, and when listed code
has come within its limit (take it off the list): the list can only shrink.
"""

from __future__ import annotations

import ast
from pathlib import Path

import unisteer

ROOT = Path(unisteer.__file__).parent
MODULE_LINES = 500
FUNCTION_LINES = 60

DEBT: dict[str, int] = {
    # modules (lines)
    "envs/base.py": 533,
    "experiments/aggregate.py": 553,
    "experiments/report.py": 538,
    "robots/episodes.py": 588,
    "robots/piper.py": 714,
    # functions (lines, def to last line)
    "data/export.py::collect": 104,
    "data/lerobot_v3.py::write_dataset": 132,
    "envs/demos.py::record_demos": 72,
    "experiments/plots.py::plot_success_curves": 69,
    "experiments/tables.py::table1": 70,
    "flow/bounded.py::regularised_target": 64,
    "flow/inversion.py::invert": 76,
    "policies/training.py::train_policy": 85,
    "robots/safety.py::SafeRobot.send_chunk": 70,
}


def sizes(root: Path = ROOT) -> dict[str, tuple[int, int]]:
    """``{name: (lines, limit)}`` of every module and every function (``path::Class.name``,
    nested functions by their chain of parents) under ``root`` (``src/unisteer``)."""
    out: dict[str, tuple[int, int]] = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        out[rel] = (len(text.splitlines()), MODULE_LINES)

        def visit(node: ast.AST, prefix: str, rel: str = rel) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}{child.name}.")
                elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    lines = child.end_lineno - child.lineno + 1
                    out[f"{rel}::{prefix}{child.name}"] = (lines, FUNCTION_LINES)
                    visit(child, f"{prefix}{child.name}.")
                else:
                    visit(child, prefix)

        visit(ast.parse(text), "")
    return out


def test_no_new_code_over_the_limits_and_the_debt_only_shrinks():
    found = sizes()
    new = {k: n for k, (n, limit) in found.items() if n > limit and k not in DEBT}
    grown = {k: (found[k][0], was) for k, was in DEBT.items() if k in found and found[k][0] > was}
    paid = sorted(k for k in DEBT if k not in found or found[k][0] <= found[k][1])
    assert not new, f"over the limit ({MODULE_LINES} lines a module, {FUNCTION_LINES} a function): {new}"
    assert not grown, f"listed code grew (now, then): {grown}"
    assert not paid, f"within its limit now (or gone): take it off DEBT: {paid}"


def test_the_walk_finds_methods_nested_functions_and_module_lengths(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(FUNCTION_LINES))
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(f"class C:\n    def f(self):\n{body}\n        def g():\n"
                                           "            pass\n")
    found = sizes(tmp_path)
    assert found["pkg/m.py::C.f"] == (FUNCTION_LINES + 3, FUNCTION_LINES)
    assert found["pkg/m.py::C.f.g"] == (2, FUNCTION_LINES)
    assert found["pkg/m.py"] == (FUNCTION_LINES + 4, MODULE_LINES)
