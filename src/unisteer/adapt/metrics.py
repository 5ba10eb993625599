"""Metric sink of an adaptation run: one JSONL file (always) and TensorBoard (optional).

Every record carries ``kind`` (``train`` / ``round`` / ``eval``), ``env_steps`` (robot control
steps so far, whoever acted), ``robot_seconds`` (``env_steps / 30 Hz``, the interaction time a real
robot would have spent), ``wall_seconds`` (since the run started, resumed runs continue the count)
and ``train_seconds`` (wall time minus evaluation time). A resumed run adds one ``resume`` record
per resume (``resume/*``: what it moved aside, see :class:`~unisteer.adapt.run.RunBase`). The
remaining keys are namespaced and documented in ``docs/adaptation.md``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any


class MetricLogger:
    """Append-only metrics: ``log(kind, record)`` writes one JSON line (and TensorBoard scalars)."""

    def __init__(self, run_dir: Path, *, tensorboard: bool = False) -> None:
        self.path = Path(run_dir) / "metrics.jsonl"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("a", encoding="utf-8")
        self._writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(Path(run_dir) / "tb"))

    def log(self, kind: str, record: dict[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        self._file.write(json.dumps({"kind": kind, **clean}) + "\n")
        self._file.flush()
        if self._writer is not None:
            step = int(record.get("env_steps", 0))
            for k, v in record.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and "/" in k:
                    self._writer.add_scalar(k, v, step)

    def close(self) -> None:
        self._file.close()
        if self._writer is not None:
            self._writer.close()


class MetricsError(ValueError):
    """A ``metrics.jsonl`` line that is not a JSON object (the message names the file and offset)."""


def read_metrics(run_dir: Path, kind: str | None = None, *, upto: int | None = None) -> list[dict[str, Any]]:
    """The records of ``run_dir/metrics.jsonl`` (optionally of one ``kind``; only the first
    ``upto`` bytes if given), in order.

    Raises :class:`MetricsError`, naming the file and the byte offset, for a line that is not a
    JSON object: a torn final line (no newline; a resume moves such a tail aside before it appends)
    or damage in the middle. The file is never modified here.
    """
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return []
    raw = path.read_bytes()[:upto]
    rows, pos = [], 0
    for line in raw.splitlines(keepends=True):
        if line.strip():
            try:
                row = json.loads(line)
                if not isinstance(row, dict):
                    raise ValueError("not a JSON object")
            except ValueError:
                what = "torn final record" if pos + len(line) == len(raw) and not line.endswith(b"\n") else (
                    "corrupt record")
                raise MetricsError(f"{path}: {what} at byte {pos}; the file was left as it is") from None
            rows.append(row)
        pos += len(line)
    return [r for r in rows if kind is None or r.get("kind") == kind]
