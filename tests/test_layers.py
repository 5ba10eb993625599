"""No module imports from a higher layer.

The floors of ``unisteer`` (decided from what each package needs; a module may import only from
strictly lower floors, never from its own floor's other packages, never upward):

    0  errors, nets      one-line user errors; torch blocks shared by policies and learners
       files             atomic writes, side files, checksummed JSON, framed-record scans
    1  flow, envs        the flow decoder and inversion (math on a velocity field); the tasks
       robots            the robot protocol, safety layer, drivers and cameras (duck-typed envs)
    2  policies, rl,     the built-in flow policies (on flow and nets); the noise actor, critics,
       human, eval       SAC, buffers and journal (on nets); the simulated human (on envs);
                         the trial protocol (on envs)
    3  adapt             the online loop and the methods (on all of the above)
    4  experiments, data, on top (data: the export of runs to datasets, on adapt)
       demo, cli

Every import is checked, also the ones inside functions (a lazy import is still a dependency).
The floors of ``flow``, ``policies``, ``envs``, ``rl`` and ``human`` are the ones issue 13 asks to
keep clean; the test walks every package so that a new upward import anywhere fails too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import unisteer

FLOORS = {
    "errors": 0, "nets": 0, "files": 0,
    "flow": 1, "envs": 1, "robots": 1,
    "policies": 2, "rl": 2, "human": 2, "eval": 2,
    "adapt": 3,
    "experiments": 4, "data": 4, "demo": 4, "cli": 4,
}
ROOT = Path(unisteer.__file__).parent


def _package(path: Path) -> str:
    return path.relative_to(ROOT).parts[0].removesuffix(".py")


def imports_of(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every ``unisteer.*`` import in the file (top level or not)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            out.append((node.lineno, "<relative>"))
    return [(line, m) for line, m in out if m.startswith("unisteer.") or m == "<relative>"]


def bad_imports(path: Path) -> list[str]:
    """The imports of ``path`` that go up or sideways, as ``file:line module``."""
    mine = _package(path)
    bad = []
    for line, module in imports_of(path):
        where = f"{path.relative_to(ROOT.parent)}:{line} {module}"
        if module == "<relative>":
            bad.append(where + " (relative import: write the absolute one)")
            continue
        theirs = module.split(".")[1]
        if theirs != mine and FLOORS[theirs] >= FLOORS[mine]:
            bad.append(where)
    return bad


def test_every_package_has_a_floor():
    packages = {_package(p) for p in ROOT.rglob("*.py") if p.name != "__init__.py" or p.parent != ROOT}
    assert packages <= set(FLOORS), packages - set(FLOORS)


@pytest.mark.parametrize("package", sorted(FLOORS, key=FLOORS.get))
def test_no_upward_or_sideways_import(package):
    files = sorted(ROOT.glob(f"{package}/**/*.py")) or [ROOT / f"{package}.py"]
    assert [b for f in files for b in bad_imports(f)] == []


def test_the_check_catches_an_upward_import(monkeypatch):
    fake = ROOT / "flow" / "__probe__.py"  # not written: the walk is fed the source directly
    src = "def f():\n    from unisteer.policies import FlowMatchingPolicy\n"
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: src if self == fake else "")
    assert bad_imports(fake) == ["unisteer/flow/__probe__.py:2 unisteer.policies"]
