"""The run directory's own files: ``config.json`` (its format and checksum), the errors of a run
directory that cannot be continued, and the check of a replayed round against the correction
records a resume set aside (docs/adaptation.md, "The run directory" and "Resume")."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unisteer.adapt.config import AdaptConfig
from unisteer.files import parse_json, seal, unseal


class RunDirError(ValueError):
    """A run directory that cannot be continued as asked: another config or base policy, a damaged
    ``config.json``, data shorter than its checkpoint says. The message names the file."""


CONFIG_FORMAT = "unisteer-run-config/2"


def config_text(cfg: AdaptConfig) -> str:
    """A run's ``config.json``: ``{"format": "unisteer-run-config/2", <the config's fields, sorted>,
    "crc32": ...}``, the checksum of its canonical form (:func:`unisteer.files.seal`)."""
    return json.dumps(seal({"format": CONFIG_FORMAT, **json.loads(cfg.to_json())}), indent=2) + "\n"


def read_config_json(path: Path) -> Any:
    """The config fields stored in a run's ``config.json`` (checked against its checksum).

    :class:`RunDirError`, one line naming the file, for a file that does not parse (with the byte
    offset), another format, or a checksum mismatch; the file is never rewritten here. A file
    written before the format field (no ``format``, no checksum) is returned as it is: the config
    comparison on resume still checks it.
    """
    try:
        saved = parse_json(path, path.read_bytes())
    except ValueError as err:
        raise RunDirError(str(err)) from None
    if not isinstance(saved, dict) or "format" not in saved:
        return saved
    if saved["format"] != CONFIG_FORMAT:
        raise RunDirError(f"{path}: unknown format {saved['format']!r} (this unisteer reads {CONFIG_FORMAT})")
    body = unseal(saved)
    if body is None:
        raise RunDirError(f"{path}: checksum mismatch (the file is damaged or was edited); "
                          "the file was left as it is")
    del body["format"]
    return body


def same_record(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two persisted records (field name -> array) are bit-identical."""
    return a.keys() == b.keys() and all(
        np.asarray(a[k]).shape == np.asarray(b[k]).shape and np.array_equal(a[k], b[k]) for k in a
    )


@dataclass
class ReplayCheck:
    """The correction records a resume set aside (written after the checkpoint by the round that is
    replayed), compared in order with the records the replayed round persists."""

    expected: list[dict[str, Any]]
    side_file: str | None = None
    torn_file: str | None = None
    torn_bytes: int = 0
    matched: int = 0
    mismatched: int = 0
    kept: int = 0  # rows written after the checkpoint and kept (a person's: not replayable)

    def check(self, record: dict[str, Any]) -> None:
        """Compare the next persisted record with the next set-aside one (past them: nothing)."""
        i = self.matched + self.mismatched
        if i < len(self.expected):
            if same_record(dict(record), self.expected[i]):
                self.matched += 1
            else:
                self.mismatched += 1

    @property
    def unreplayed(self) -> int:
        return len(self.expected) - self.matched - self.mismatched

    def record(self) -> dict[str, Any]:
        return {"set_aside": len(self.expected), "side_file": self.side_file, "torn_file": self.torn_file,
                "torn_bytes": self.torn_bytes, "replay_matched": self.matched,
                "replay_mismatched": self.mismatched, "unreplayed": self.unreplayed, "kept": self.kept}


def report_replay(run_dir: Path, round_index: int, check: ReplayCheck | None) -> None:
    """After a replayed round's checkpoint: how its regenerated correction records matched the
    set-aside ones, appended to ``resume.jsonl`` (a one-line warning on stderr on any mismatch);
    nothing when nothing was set aside."""
    if check is None or not (check.expected or check.torn_bytes):
        return
    with (run_dir / "resume.jsonl").open("a") as f:
        f.write(json.dumps({"event": "replay_checked", "round": round_index, **check.record()}) + "\n")
    if check.mismatched or check.unreplayed:
        print(f"{run_dir}: the replayed round regenerated {check.matched} of "
              f"{len(check.expected)} set-aside correction records identically ({check.mismatched} "
              f"differ, {check.unreplayed} not regenerated; the originals stay in {check.side_file})",
              file=sys.stderr)


def resume_totals(run_dir: Path) -> dict[str, int]:
    """Totals of ``run_dir/resume.jsonl``: resumes, correction records set aside and how the replays
    matched them, a person's rows kept, torn bytes moved aside (all 0 for a run never resumed)."""
    path = run_dir / "resume.jsonl"
    events = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    starts = [e for e in events if e["event"] == "resume"]
    checks = [e for e in events if e["event"] == "replay_checked"]
    return {
        "resumes": len(starts),
        "set_aside": sum(e["set_aside"] for e in starts),
        "kept": sum(e.get("kept", 0) for e in starts),
        "torn_bytes": sum(e["torn_bytes"] for e in starts),
        "replay_matched": sum(e["replay_matched"] for e in checks),
        "replay_mismatched": sum(e["replay_mismatched"] for e in checks),
    }


def record_robot(run_dir: Path, state: Any, settings: dict[str, Any], *, resume: bool) -> None:
    """Append what the real robot runs with this time (``SceneEnv.settings``: limits, calibration,
    CAN port, speed, episode settings) to ``run_dir/robot.jsonl``, one line per start or resume
    (``state``: the run's :class:`~unisteer.adapt.accounting.LoopState`), so every stretch of the
    run names the arm's settings (a resume may change them)."""
    line = {"event": "resume" if resume else "start", "round": state.round, "env_steps": state.env_steps,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **settings}
    with (run_dir / "robot.jsonl").open("a") as f:
        f.write(json.dumps(line, default=str) + "\n")
