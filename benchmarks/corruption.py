"""Corruption table: damage copies of a finished run directory, resume them (and evaluate them), and
check that each damage is handled with a one-line message and that no data is destroyed on disk.

    OMP_NUM_THREADS=1 python benchmarks/corruption.py [--runs runs] [--work runs/bench/corruption]

One small ``unisteer adapt`` run is made (``--budget``), then for each case a copy of it is damaged
and ``unisteer adapt ... --resume`` (the crafted pickle: also ``unisteer eval --policy RUN_DIR``)
runs on the copy in a subprocess; the demo-store cases damage a copy of a small demonstration
store (``unisteer demos --n 2``) and append to it (``unisteer demos --n 1 --out COPY``). A case is
*handled* when

* the command prints exactly one line on stderr naming the damaged file (for damage that must stop
  the run: exit status 2; for a torn final record written after the last checkpoint, which a crash
  leaves behind: the run continues, the record is moved aside and counted in ``metrics.jsonl``);
* no data is destroyed: every file of the copy keeps its bytes, except that a file a resume moved a
  tail out of equals its old bytes cut at the tail, and the tail is byte for byte in the side file;
* the crafted pickle's payload did not run (it would create a marker file).

Prints a table and writes JSON (``--json``) and Markdown (``--md``).
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

SETS = ("episodes_per_round=3", "warmup_episodes=1", "eval_every_rounds=100", "utd_ratio=2",
        "burst_updates=0")


class _Payload:
    """Unpickling this creates ``marker`` (a harmless stand-in for arbitrary code)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def adapt_cmd(out: Path, runs: Path, budget: int) -> list[str]:
    cmd = [sys.executable, "-m", "unisteer.cli", "adapt", "--task", "pick_spoon", "--method", "unisteer",
           "--seed", "0", "--budget", str(budget), "--out", str(out), "--runs", str(runs), "--no-progress"]
    for s in SETS:
        cmd += ["--set", s]
    return cmd


def eval_cmd(run_dir: Path) -> list[str]:
    return [sys.executable, "-m", "unisteer.cli", "eval", "--task", "pick_spoon", "--policy", str(run_dir),
            "--no-progress"]


def demos_cmd(store: Path, n: int) -> list[str]:
    return [sys.executable, "-m", "unisteer.cli", "demos", "--task", "pick_spoon", "--n", str(n), "--out",
            str(store), "--no-progress"]


# ---------------------------------------------------------------- the damage
def cut_journal(d: Path) -> str:
    p = d / "demo_buffer.journal"
    p.write_bytes(p.read_bytes()[:-5])
    return "demo_buffer.journal: last 5 bytes cut (a record the checkpoint counted)"


def torn_journal_tail(d: Path) -> str:
    p = d / "demo_buffer.journal"
    p.write_bytes(p.read_bytes() + b"\xabREC" + b"\x07" * 40)  # an append killed after 44 bytes
    return "demo_buffer.journal: a torn 44-byte record after the checkpoint (a kill inside an append)"


def _scramble(d: Path, name: str, n: int, seed: int) -> str:
    """Overwrite ``n`` bytes in the middle of ``d/name`` with random ones."""
    p = d / name
    raw = bytearray(p.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + n] = np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()
    p.write_bytes(bytes(raw))
    return f"{name}: {n} random bytes at byte {mid} of {len(raw)}"


def torn_metrics_tail(d: Path) -> str:
    p = d / "metrics.jsonl"
    tail = b'{"kind": "round", "round": 9, "env_'  # a write killed mid-line
    p.write_bytes(p.read_bytes() + tail)
    return f"metrics.jsonl: a torn {len(tail)}-byte record after the checkpoint (a kill inside a write)"


def scramble_journal(d: Path) -> str:
    return _scramble(d, "demo_buffer.journal", 100, seed=0)


def scramble_metrics(d: Path) -> str:
    return _scramble(d, "metrics.jsonl", 20, seed=1)


def _cut_half(d: Path, name: str) -> str:
    """Cut ``d/name`` to its first half."""
    p = d / name
    n = p.stat().st_size
    p.write_bytes(p.read_bytes()[: n // 2])
    return f"{name}: cut to {n // 2} of {n} bytes"


def half_checkpoint(d: Path) -> str:
    return _cut_half(d, "checkpoint.pt")


def flipped_checkpoint(d: Path) -> str:
    p = d / "checkpoint.pt"
    raw = bytearray(p.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    p.write_bytes(bytes(raw))
    return "checkpoint.pt: one byte flipped in the middle"


def garbage_config(d: Path) -> str:
    (d / "config.json").write_text('{"task": "pick_spo')
    return "config.json: replaced by a cut-off JSON object"


def edited_config(d: Path) -> str:
    p = d / "config.json"
    text = p.read_text()
    edited = text.replace('"seed": 0', '"seed": 1', 1)
    assert edited != text, "the run's config.json has no seed 0"
    p.write_text(edited)
    return "config.json: one value edited (seed 0 to 1; still valid JSON)"


def scramble_episode(d: Path) -> str:
    return _scramble(d, "episode_000001.parquet", 20, seed=2)


def cut_manifest(d: Path) -> str:
    return _cut_half(d, "manifest.json")


def edited_manifest(d: Path) -> str:
    p = d / "manifest.json"
    manifest = json.loads(p.read_text())
    manifest["episodes"][0]["success"] = False
    p.write_text(json.dumps(manifest, indent=1))
    return "manifest.json: one episode entry edited (still valid JSON)"


def crafted_checkpoint(d: Path) -> str:
    import torch

    bio = io.BytesIO()
    torch.save({"config": {}, "state": {}, "agent": _Payload(str(d.parent / f"{d.name}.pwned"))}, bio)
    (d / "checkpoint.pt").write_bytes(bio.getvalue())
    return "checkpoint.pt: a pickle whose unpickling would create a file"


CASES: dict[str, tuple[Callable[[Path], str], str, str]] = {
    # name: (damage, command, expected outcome "refused" | "moved aside")
    "truncated tail (journal)": (cut_journal, "adapt", "refused"),
    "torn final record after the checkpoint (journal)": (torn_journal_tail, "adapt", "moved aside"),
    "torn final record after the checkpoint (metrics)": (torn_metrics_tail, "adapt", "moved aside"),
    "random bytes mid-file (journal)": (scramble_journal, "adapt", "refused"),
    "random bytes mid-file (metrics)": (scramble_metrics, "adapt", "refused"),
    "half checkpoint": (half_checkpoint, "adapt", "refused"),
    "one flipped byte (checkpoint)": (flipped_checkpoint, "adapt", "refused"),
    "garbage config": (garbage_config, "adapt", "refused"),
    "edited config (checksum)": (edited_config, "adapt", "refused"),
    "crafted pickle (adapt --resume)": (crafted_checkpoint, "adapt", "refused"),
    "crafted pickle (eval --policy)": (crafted_checkpoint, "eval", "refused"),
    "random bytes mid-file (demo episode)": (scramble_episode, "demos", "refused"),
    "half manifest (demo store)": (cut_manifest, "demos", "refused"),
    "edited manifest (demo store)": (edited_manifest, "demos", "refused"),
}


# ---------------------------------------------------------------- the checks
def snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def data_kept(before: dict[str, bytes], after: dict[str, bytes]) -> tuple[bool, list[str]]:
    """Whether every file of ``before`` survives in ``after``: unchanged, or grown by appends, or cut
    at a tail that a new side file (``<name>.aside-<i>`` / ``.torn-<i>``) holds byte for byte.
    Returns the verdict and the names of the files that changed."""
    changed = [name for name, raw in before.items() if after.get(name) != raw]
    new = {n: raw for n, raw in after.items() if n not in before}
    for name in changed:
        old, now = before[name], after.get(name)
        if now is None:
            return False, changed
        if now.startswith(old) or name in REWRITTEN:
            continue  # appended to, or rewritten (atomically) by the resumed run
        # cut at a torn tail that moved aside byte for byte (then appended to by the resumed run)
        torn = b"".join(raw for n, raw in sorted(new.items()) if n.startswith(f"{name}.torn-"))
        keep = len(old) - len(torn)
        if not torn or old[keep:] != torn or not now.startswith(old[:keep]):
            return False, changed
    return True, changed


REWRITTEN = ("summary.json", "config.json", "checkpoint.pt")
"""Files a resume that goes on may rewrite (atomically, with a newer state)."""


def case_command(command: str, d: Path, runs: Path, budget: int) -> list[str]:
    """The command line a case runs on its damaged copy ``d``."""
    if command == "adapt":
        return adapt_cmd(d, runs, budget) + ["--resume"]
    return eval_cmd(d) if command == "eval" else demos_cmd(d, 1)


def moved_aside(d: Path, after: dict[str, bytes]) -> bool:
    """One ``resume`` metrics record counting one torn record (journal or metrics), and its side file."""
    from unisteer.adapt.metrics import read_metrics

    torn = [r for r in read_metrics(d, "resume")
            if r.get("resume/torn_records") or r.get("resume/metrics_torn_records")]
    return len(torn) == 1 and any(".torn-" in n for n in after)


def run_case(name: str, bases: dict[str, Path], work: Path, runs: Path, budget: int) -> dict[str, Any]:
    damage, command, expected = CASES[name]
    d = work / name.replace(" ", "_").replace("(", "").replace(")", "").replace("-", "_")
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(bases["demos" if command == "demos" else "run"], d)
    what = damage(d)
    marker = d.parent / f"{d.name}.pwned"
    before = snapshot(d)
    cmd = case_command(command, d, runs, budget)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    after = snapshot(d)
    kept, changed = data_kept(before, after)
    if expected == "refused":
        ok_status = proc.returncode == 2 and after == before
    else:
        ok_status = proc.returncode == 0 and moved_aside(d, after)
    one_line = len(lines) == 1 and "Traceback" not in proc.stderr
    damaged_file = what.split(":")[0]
    names_file = bool(lines) and damaged_file in lines[0]
    handled = ok_status and one_line and names_file and kept and not marker.exists()
    return {
        "case": name,
        "damage": what,
        "command": " ".join(["unisteer", *cmd[3:]]).replace(str(work), "WORK").replace(str(runs), "RUNS"),
        "expected": expected,
        "returncode": proc.returncode,
        "stderr_lines": len(lines),
        "message": lines[0].replace(str(work), "WORK") if lines else "",
        "names_the_file": names_file,
        "data_kept": kept,
        "files_changed": changed,
        "payload_ran": marker.exists(),
        "handled": handled,
    }


def to_markdown(res: dict[str, Any]) -> str:
    m = res["machine"]
    out = [
        "# Corruption table: damaged run directories and demo stores fail loudly and keep their data",
        "",
        f"Command (from the repository root): `{res['invocation']}` at commit `{res['git_commit']}`"
        + (f" with uncommitted changes to {', '.join(f'`{f}`' for f in res['uncommitted'])}."
           if res.get("uncommitted") else "."),
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs (shared), {m['platform']}, "
        f"torch {m['torch']}.",
        f"Each case damages a copy of one finished run (`{res['base_command']}`) or, for the demo "
        f"store, of a small store (`{res['demo_store_command']}`) and runs the command "
        "shown on it. *Handled*: one line on stderr naming the damaged file, exit status 2 and every "
        "file unchanged (refused), or for a torn record after the checkpoint: the run goes on, the "
        "record is moved aside byte for byte and counted in `metrics.jsonl` (moved aside); and the "
        "crafted pickle's payload never runs.",
        "",
        "| case | damage | expected | exit | stderr lines | message | data kept | handled |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        msg = r["message"].replace("|", "\\|")
        out.append(f"| {r['case']} | {r['damage']} | {r['expected']} | {r['returncode']} | "
                   f"{r['stderr_lines']} | `{msg}` | {'yes' if r['data_kept'] else 'NO'} | "
                   f"{'yes' if r['handled'] else 'NO'} |")
    out += ["", f"Handled: **{res['handled']}/{len(res['rows'])}**.", ""]
    return "\n".join(out)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos and base policies")
    p.add_argument("--work", type=Path, default=Path("runs/bench/corruption"))
    p.add_argument("--budget", type=int, default=600)
    p.add_argument("--json", type=Path, default=Path("docs/results/corruption.json"))
    p.add_argument("--md", type=Path, default=Path("docs/results/corruption.md"))
    args = p.parse_args()
    from machine import machine_info  # beside this script
    from soak_resume import _git_commit, uncommitted_files

    commit, uncommitted = _git_commit(), uncommitted_files((args.json, args.md))
    bases = {"run": args.work / "finished", "demos": args.work / "demo_store"}
    for key, cmd, done in (("run", adapt_cmd(bases["run"], args.runs, args.budget), "summary.json"),
                           ("demos", demos_cmd(bases["demos"], 2), "episode_000001.parquet")):
        if not (bases[key] / done).exists():
            if bases[key].exists():
                shutil.rmtree(bases[key])
            subprocess.run(cmd, check=True, capture_output=True, timeout=1800)
    rows = []
    for name in CASES:
        rows.append(run_case(name, bases, args.work, args.runs, args.budget))
        r = rows[-1]
        print(f"{name:45s} exit {r['returncode']}  lines {r['stderr_lines']}  kept {r['data_kept']}  "
              f"handled {r['handled']}: {r['message'][:120]}", flush=True)
    res = {
        "benchmark": "corruption",
        "invocation": "OMP_NUM_THREADS=1 python benchmarks/corruption.py " + " ".join(sys.argv[1:]),
        "git_commit": commit,
        "uncommitted": uncommitted,
        "base_command": " ".join(["unisteer", *adapt_cmd(Path("WORK/finished"), Path("RUNS"),
                                                         args.budget)[3:]]),
        "demo_store_command": " ".join(["unisteer", *demos_cmd(Path("WORK/demo_store"), 2)[3:]]),
        "machine": machine_info(threads=1),
        "rows": rows,
        "handled": sum(r["handled"] for r in rows),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1) + "\n")
    args.md.write_text(to_markdown(res))
    print(f"handled {res['handled']}/{len(rows)}")
    return 0 if res["handled"] == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
