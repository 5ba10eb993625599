"""``unisteer export --format lerobot``: a run directory's rollouts and demo buffer as LeRobotDataset v3.

What a UniSteer / DSRL run directory stores, and so what can be exported (docs/export.md):

* ``checkpoint.pt`` -> ``rl_buffer``: every executed chunk of the run up to the last checkpoint
  (the last ``replay_capacity`` of them): the actor's observation, the noise ``z`` (the exact
  inverse of the human chunk on a takeover), the chunk reward, ``terminated`` / ``truncated`` and
  the next observation; ``intervention_buffer``: the takeover rows of it again. Executed actions
  are **not** stored: a policy chunk is ``G(s, z)`` of the frozen base policy, decoded again here
  (the base policy is loaded and checked against the run's fingerprint).
* ``demo_buffer.journal``: every completed correction (also those after the last checkpoint):
  the human chunk ``a_h (H, 7)``, the inverted noise after bound handling (the SFT target) and
  its ``inversion_error`` (action MSE of that target in normalised units; -1: no inversion).

One frame is one chunk (fps = control rate / ``execute_steps``). Rollout episodes come first
(``source = 0``), split where an episode ended or the chain of observations breaks; then the demo
buffer (``source = 1``), one episode per takeover segment. Everything is read and checked before
anything is written; the dataset is written to a temporary sibling of ``out`` and renamed.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unisteer.adapt.loop import NO_INVERSION
from unisteer.constants import CONTROL_HZ
from unisteer.data.lerobot_v3 import Feature, Frames, column_names, write_dataset
from unisteer.errors import UserError

ACTION_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper"]
PROPRIO_NAMES = ["tcp_x", "tcp_y", "tcp_z", "tcp_rx", "tcp_ry", "tcp_rz", "gripper_openness"]
DECODE_BATCH = 512


@dataclass
class ExportReport:
    """What :func:`export_lerobot` wrote: counts, and what the run did not hold."""

    out: str
    fps: float
    rollout_episodes: int = 0
    rollout_frames: int = 0
    rollout_takeovers: int = 0
    rollout_rows_overwritten: int = 0
    demo_episodes: int = 0
    demo_frames: int = 0
    demo_rows_matched: int = 0
    journal_torn_bytes: int = 0
    videos: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _digest(row: np.ndarray) -> bytes:
    """A 16-byte key for the bytes of one row (camera frames make rows tens of kB)."""
    return hashlib.blake2b(row.tobytes(), digest_size=16).digest()


def _row_keys(data: dict[str, np.ndarray], obs_keys: list[str], with_z: bool) -> list[bytes]:
    """One byte string per row identifying the transition (observations, reward, flags, z)."""
    n = len(data["reward"])
    if n == 0:
        return []
    parts = [data[f"obs/{k}"].reshape(n, -1) for k in obs_keys]
    parts += [data[f"next_obs/{k}"].reshape(n, -1) for k in obs_keys]
    cols = [np.ascontiguousarray(p).view(np.uint8).reshape(n, -1) for p in parts]
    for k in ("reward", "terminated") + (("z",) if with_z else ()):
        cols.append(np.ascontiguousarray(data[k]).view(np.uint8).reshape(n, -1))
    flat = np.concatenate(cols, axis=1)
    return [_digest(row) for row in flat]


def _buffer_rows(state: dict[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    """A replay buffer's ``state_dict`` -> its rows in the order they were added, and how many
    older rows the ring overwrote."""
    size, ptr, cap = int(state["size"]), int(state["ptr"]), int(state["capacity"])
    data = {k: np.asarray(v)[:size] for k, v in state["data"].items()}
    if size == cap and ptr:
        order = np.concatenate([np.arange(ptr, size), np.arange(ptr)])
        data = {k: v[order] for k, v in data.items()}
    return data, int(state["num_added"]) - size


def _obs_bytes(data: dict[str, np.ndarray], prefix: str, obs_keys: list[str]) -> list[bytes]:
    n = len(data["reward"])
    parts = [np.ascontiguousarray(data[f"{prefix}/{k}"]).reshape(n, -1).view(np.uint8) for k in obs_keys]
    flat = np.concatenate(parts, axis=1) if parts else np.zeros((n, 0), np.uint8)
    return [_digest(row) for row in flat]


def _chains(data: dict[str, np.ndarray], obs_keys: list[str]) -> tuple[np.ndarray, list[int]]:
    """The rows in the order they ran, and the lengths of the episodes they form.

    Row ``j`` follows row ``i`` when ``i`` did not end its episode (``terminated`` / ``truncated``)
    and ``obs[j] == next_obs[i]`` (bit for bit: both were stored from the same arrays). The rows
    are chained so, whatever order the buffer holds them in (the asynchronous learner adds a
    takeover's row once its inversion has run, after later chunks; a full ring starts mid-run);
    each chain is one episode, or the part of one the buffer kept. Chains come in the buffer
    order of their first row. Returns ``(order, lengths)``, ``order`` a permutation of the rows."""
    n = len(data["reward"])
    if n == 0:
        return np.zeros(0, np.int64), []
    obs, nxt = _obs_bytes(data, "obs", obs_keys), _obs_bytes(data, "next_obs", obs_keys)
    done = data["terminated"].astype(bool) | data["truncated"].astype(bool)
    by_obs: dict[bytes, list[int]] = {}
    for j, key in enumerate(obs):
        by_obs.setdefault(key, []).append(j)
    succ = np.full(n, -1, np.int64)
    has_pred = np.zeros(n, bool)
    for i in range(n):
        if done[i]:
            continue
        for j in by_obs.get(nxt[i], []):
            if j != i and not has_pred[j]:
                succ[i], has_pred[j] = j, True
                break
    order, lengths, seen = [], [], np.zeros(n, bool)
    for head in [i for i in range(n) if not has_pred[i]] + list(range(n)):  # then any cycle's rows
        length, i = 0, head
        while i >= 0 and not seen[i]:
            seen[i] = True
            order.append(i)
            length += 1
            i = int(succ[i])
        if length:
            lengths.append(length)
    return np.asarray(order, np.int64), lengths


class _Run:
    """A run directory, read and checked (no file is written or modified)."""

    def __init__(self, run_dir: Path) -> None:
        from unisteer.adapt.checkpoint import load_checkpoint, path_from_run, policy_fingerprint
        from unisteer.adapt.config import AdaptConfig
        from unisteer.adapt.learner import steered_policy
        from unisteer.policies import FlowMatchingPolicy
        from unisteer.rl.journal import scan_journal

        if not run_dir.is_dir():
            raise UserError(f"{run_dir} is not a directory")
        if not (run_dir / "checkpoint.pt").is_file():
            raise UserError(f"{run_dir} has no checkpoint.pt (not an adaptation run, or no round completed)")
        ck = load_checkpoint(run_dir / "checkpoint.pt")
        try:
            self.cfg = AdaptConfig.from_dict(ck["config"])
        except (TypeError, ValueError, KeyError) as err:
            raise UserError(f"{run_dir}/checkpoint.pt: unreadable config ({err})") from None
        if "rl_buffer" not in ck:
            raise UserError(
                f"{run_dir}: a {self.cfg.method} run keeps no noise-space buffers; export reads "
                "UniSteer and DSRL runs (DAgger's human data is dagger_data.npz)"
            )
        policy_dir = path_from_run(ck.get("policy_dir"), run_dir)
        if policy_dir is None or not (policy_dir / "config.json").is_file():
            raise UserError(
                f"{run_dir}: its base policy ({policy_dir}) is missing; it is needed to decode "
                "the executed chunks"
            )
        policy = FlowMatchingPolicy.load(policy_dir)
        if ck.get("fingerprint") and policy_fingerprint(policy) != ck["fingerprint"]:
            raise UserError(
                f"{run_dir}: the base policy at {policy_dir} is not the one the run steered "
                "(weights fingerprint differs)"
            )
        self.steered = steered_policy(self.cfg, policy)
        self.rl, self.overwritten = _buffer_rows(ck["rl_buffer"])
        self.takeover_keys = set()
        if ck.get("intervention_buffer") is not None:
            rows, _ = _buffer_rows(ck["intervention_buffer"])
            self.takeover_keys = set(_row_keys(rows, self.obs_keys, with_z=True))
        self.demo: dict[str, np.ndarray] | None = None
        self.torn = 0
        journal = run_dir / "demo_buffer.journal"
        if journal.is_file():
            scan = scan_journal(journal)  # read only: a torn tail is left where it is, and skipped
            self.torn = 0 if scan.torn is None else len(scan.raw) - scan.torn
            if scan.records:
                self.demo = {k: np.concatenate([r[k] for r in scan.records]) for k in scan.records[0]}

    @property
    def obs_keys(self) -> list[str]:
        return sorted(k.split("/", 1)[1] for k in self.rl if k.startswith("obs/"))

    # ------------------------------------------------------------------ per-row conversions
    def state_units(self, s: np.ndarray) -> np.ndarray:
        """The actor's normalised ``state`` rows -> the environment's units (float32)."""
        p = self.steered.policy
        with torch.no_grad():
            return p.state_normalizer.unnormalize(torch.as_tensor(s).to(p.dtype)).float().numpy()

    def decode(self, rows: dict[str, np.ndarray]) -> np.ndarray:
        """``G(s, z)`` of every row: ``(N, H, 7)`` float32 in environment units."""
        st, out = self.steered, []
        n = len(rows["reward"])
        for a in range(0, n, DECODE_BATCH):
            sl = slice(a, a + DECODE_BATCH)
            z = torch.as_tensor(rows["z"][sl])
            if st.actor_view == "state":
                cond = st.cond_of_stored_state(rows["obs/state"][sl])
            elif st.actor_view == "prefix":
                cond = torch.as_tensor(rows["obs/cond"][sl]).to(st.policy.dtype)
            else:  # cnn: the images are in the row; the proprio back in the environment's units
                obs = {cam: rows[f"obs/{cam}"][sl] for cam in st.policy.config.camera_names}
                cond = st.encode({**obs, "state": self.state_units(rows["obs/state"][sl])})
            out.append(st.decode(z, cond).astype(np.float32))
        return np.concatenate(out) if out else np.zeros((0, st.horizon, st.action_dim), np.float32)


def _frames_of(
    run: _Run,
    rows: dict[str, np.ndarray],
    *,
    executed: np.ndarray,
    human: np.ndarray,
    takeover: np.ndarray,
    target: np.ndarray,
    error: np.ndarray,
    source: int,
) -> dict[str, np.ndarray]:
    st, n = run.steered, len(rows["reward"])
    cols = {
        "observation.state": run.state_units(rows["obs/state"]),
        "action": executed[:, : st.execute_steps].reshape(n, -1),
        "action.human": human.reshape(n, -1),
        "is_intervention": takeover.astype(bool),
        "noise": rows["z"].reshape(n, -1).astype(np.float32),
        "noise.target": target.reshape(n, -1).astype(np.float32),
        "inversion_error": error.astype(np.float32),
        "next.reward": rows["reward"].astype(np.float32),
        "next.done": rows["terminated"].astype(bool),
        "next.truncated": rows["truncated"].astype(bool),
        "source": np.full(n, source, np.int64),
    }
    if "obs/cond" in rows:
        cols["observation.cond"] = rows["obs/cond"].astype(np.float32)
    for cam in st.policy.config.camera_names if st.actor_view == "cnn" else []:
        cols[f"observation.images.{cam}"] = rows[f"obs/{cam}"]
    return cols


def _features(run: _Run, cols: dict[str, np.ndarray]) -> dict[str, Feature]:
    st = run.steered
    c = st.policy.config
    R, A = st.actor_noise_shape
    state_names = PROPRIO_NAMES if c.use_images else None
    out = {
        "observation.state": Feature("float32", (int(c.state_dim),), state_names),
        "action": Feature(
            "float32", (st.execute_steps * A,), column_names("t", st.execute_steps, ACTION_NAMES)
        ),
        "action.human": Feature("float32", (st.horizon * A,), column_names("t", st.horizon, ACTION_NAMES)),
        "is_intervention": Feature("bool", (1,)),
        "noise": Feature("float32", (R * A,), column_names("z", R, [f"a{i}" for i in range(A)])),
        "noise.target": Feature("float32", (R * A,), column_names("z", R, [f"a{i}" for i in range(A)])),
        "inversion_error": Feature("float32", (1,)),
        "next.reward": Feature("float32", (1,)),
        "next.done": Feature("bool", (1,)),
        "next.truncated": Feature("bool", (1,)),
        "source": Feature("int64", (1,)),
    }
    if "observation.cond" in cols:
        out["observation.cond"] = Feature("float32", (int(c.cond_dim),))
    for key in cols:
        if key.startswith("observation.images."):
            out[key] = Feature("video", tuple(cols[key].shape[1:]))
    return out


def collect(run_dir: str | Path) -> tuple[Frames, ExportReport, _Run]:
    """Read a run directory into the frames of its dataset (nothing is written)."""
    run = _Run(Path(run_dir))
    st = run.steered
    fps = CONTROL_HZ / st.execute_steps
    report = ExportReport(
        out="", fps=fps, rollout_rows_overwritten=run.overwritten, journal_torn_bytes=run.torn
    )
    R, A = st.actor_noise_shape
    keys = run.obs_keys
    parts, lengths, tasks = [], [], []

    # The demo buffer's rows by transition, to give the rollouts' takeovers their human chunk.
    demo_by_key: dict[bytes, list[int]] = {}
    if run.demo is not None:
        for i, k in enumerate(_row_keys(run.demo, keys, with_z=False)):
            demo_by_key.setdefault(k, []).append(i)

    order, rl_lengths = _chains(run.rl, keys)
    rl, n = {k: v[order] for k, v in run.rl.items()}, len(order)
    if n:
        takeover = np.array([k in run.takeover_keys for k in _row_keys(rl, keys, with_z=True)], bool)
        executed = run.decode(rl)
        human = np.zeros((n, st.horizon, A), np.float32)
        target = np.zeros((n, R, A), np.float32)
        error = np.full(n, NO_INVERSION, np.float32)
        for i, k in enumerate(_row_keys(rl, keys, with_z=False)):
            hits = demo_by_key.get(k) if takeover[i] else None
            if hits:
                j = hits[0]
                human[i], target[i], error[i] = (
                    run.demo["action_h"][j],
                    run.demo["z"][j],
                    run.demo["inversion_error"][j],
                )
                executed[i] = run.demo["action_h"][j]  # what the robot executed: the human's chunk
                report.demo_rows_matched += 1
        parts.append(
            _frames_of(
                run,
                rl,
                executed=executed,
                human=human,
                takeover=takeover,
                target=target,
                error=error,
                source=0,
            )
        )
        lens = rl_lengths
        lengths += lens
        tasks += [run.cfg.task] * len(lens)
        report.rollout_episodes, report.rollout_frames = len(lens), n
        report.rollout_takeovers = int(takeover.sum())
    if run.demo is not None:
        d_order, lens = _chains(run.demo, keys)
        d, m = {k: v[d_order] for k, v in run.demo.items()}, len(d_order)
        parts.append(
            _frames_of(
                run,
                d,
                executed=d["action_h"],
                human=d["action_h"],
                takeover=np.ones(m, bool),
                target=d["z"],
                error=d["inversion_error"],
                source=1,
            )
        )
        lengths += lens
        tasks += [run.cfg.task] * len(lens)
        report.demo_episodes, report.demo_frames = len(lens), m
    if not parts:
        raise UserError(f"{run_dir}: the run holds no executed chunk and no correction to export")
    columns = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    features = _features(run, columns)
    report.videos = [k for k, f in features.items() if f.dtype == "video"]
    if st.policy.config.use_images and not report.videos:
        report.notes.append(
            "image run with actor_obs=prefix: the buffers hold the prefix embedding, not the "
            "camera images, so there is no video"
        )
    if report.rollout_rows_overwritten:
        report.notes.append(
            f"the replay ring had overwritten its {report.rollout_rows_overwritten} oldest chunks"
        )
    if report.rollout_takeovers > report.demo_rows_matched:
        report.notes.append(
            f"{report.rollout_takeovers - report.demo_rows_matched} takeover chunks have no demo "
            "buffer row: their action is G(s, z) of the stored inverse"
        )
    extra = {
        "unisteer": {
            "run_dir": str(run_dir),
            "method": run.cfg.method,
            "task": run.cfg.task,
            "execute_steps": st.execute_steps,
            "horizon": st.horizon,
            "noise_param": st.noise_param,
            "control_hz": CONTROL_HZ,
            "source": {"0": "rollouts (checkpoint.pt rl_buffer)", "1": "demo buffer (journal)"},
        }
    }
    return Frames(features, columns, lengths, tasks, extra_info=extra), report, run


def check_out(out: str | Path) -> Path:
    """``out`` must not exist (or be an empty directory), and its parent must be writable."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out} exists and is not an empty directory; choose a new --out")
    parent = out.absolute().parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UserError(f"cannot create {out}: {parent} is not a writable directory")
    return out


def export_lerobot(run_dir: str | Path, out: str | Path) -> ExportReport:
    """Export a run directory to a LeRobotDataset v3.0 at ``out`` (layout: :mod:`unisteer.data.lerobot_v3`).

    Raises :class:`UserError` (before anything is created) for a missing or unusable run directory or an
    ``out`` that exists and is not empty; a failure while writing removes what was written."""
    out = check_out(out)
    frames, report, run = collect(run_dir)
    tmp = out.absolute().parent / f".{out.name}.tmp-{os.getpid()}"
    try:
        write_dataset(tmp, frames, fps=report.fps, robot_type=f"unisteer-sim/{run.cfg.task}")
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    report.out = str(out)
    return report


def report_json(report: ExportReport) -> str:
    return json.dumps(report.__dict__)
