"""The episode loop exists once (issue 24): one chunk step, one learner-side ingest.

Read from the source (AST), so a second copy fails here however it is written: a call to the
human's ``intervene`` anywhere in ``unisteer.adapt`` but the stepper is a second chunk step; a
write to the noise methods' buffers outside the ingest is a second ingest; every scheduler and
both DAgger variants must step through :class:`ChunkStepper`, and every noise-method scheduler
must hand its chunks to ``_ingest_chunk``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import unisteer.adapt

ADAPT = Path(unisteer.adapt.__file__).parent


def _calls(path: Path) -> list[tuple[str, str, str]]:
    """``(function, receiver, attribute)`` of every ``receiver.attribute(...)`` call in the file
    (``function``: the innermost enclosing def, ``""`` at module level)."""
    out: list[tuple[str, str, str]] = []

    def visit(node: ast.AST, where: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = child.name if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef) else where
            if isinstance(child, ast.Call) and isinstance(child.func, ast.Attribute):
                out.append((where, ast.unparse(child.func.value), child.func.attr))
            visit(child, name)

    visit(ast.parse(path.read_text()), "")
    return out


def _names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return ({n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
            | {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)})


def test_only_the_stepper_asks_the_human():
    where = [(p.name, fn) for p in sorted(ADAPT.glob("*.py"))
             for fn, _, attr in _calls(p) if attr == "intervene"]
    assert where == [("stepper.py", "step")]


def test_the_noise_methods_buffers_are_written_in_the_ingest_only():
    buffers = {"self.rl_buffer", "self.intervention_buffer", "self.demo_buffer"}
    where = sorted({(p.name, fn) for p in sorted(ADAPT.glob("*.py"))
                    for fn, recv, attr in _calls(p) if attr == "add" and recv in buffers})
    # _write_correction: every correction; _store_policy_chunk: the policy's chunks
    assert where == [("loop.py", "_store_policy_chunk"), ("loop.py", "_write_correction")]


def test_every_scheduler_and_both_dagger_variants_use_the_one_stepper_and_ingest():
    for module in ("loop.py", "ray_workers.py", "dagger.py", "hg_dagger.py"):
        assert "ChunkStepper" in _names(ADAPT / module), module
    for module in ("loop.py", "ray_workers.py"):  # the learner thread runs loop.py's episodes
        assert "_ingest_chunk" in _names(ADAPT / module), module
    assert "_write_correction" in _names(ADAPT / "async_loop.py")  # its correction jobs
