"""Replay buffers: a fixed-capacity numpy ring of chunk transitions, and the UniSteer demo buffer.

One row is one executed chunk::

    obs/<key>        obs_spec[key] shape, dtype    observation at the chunk start
    z                (H, A) float32                noise that produced the chunk (or the inverted
                                                   correction hat z_h on a human takeover)
    reward           () float32                    chunk reward
    next_obs/<key>   as obs                        observation after the chunk
    terminated       () bool                       real episode end: no bootstrap
    truncated        () bool                       time limit: bootstrap (recorded only)
    <extra fields>   extra_spec shapes              DemoBuffer: action_h (H, A), inversion_error ()

``sample(B)`` returns ``{"obs": {key: (B, ...)}, "next_obs": {...}, "z": (B, H, A), "reward": (B,),
"terminated": (B,) float32, "truncated": (B,) float32, <extras>}`` as torch tensors, drawn
uniformly with replacement by the buffer's own seeded ``numpy.random.Generator``.

Persistence: ``save(path)`` / ``ReplayBuffer.load(path)`` write a full ``.npz`` snapshot (with the
ring position and RNG state). With ``journal=path`` every ``add`` is also appended to an on-disk
append-only journal (see :mod:`unisteer.rl.journal`), so a growing demo buffer survives a crash;
``ReplayBuffer.from_journal(path, ...)`` rebuilds it.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unisteer.rl.journal import Journal, read_journal

FieldSpec = Mapping[str, tuple[tuple[int, ...], Any]]
"""``{name: (shape, dtype)}`` of one row (no batch dimension)."""


def _norm_spec(spec: FieldSpec) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    return {str(k): (tuple(int(d) for d in shape), np.dtype(dtype)) for k, (shape, dtype) in spec.items()}


class ReplayBuffer:
    """Ring buffer of chunk transitions with numpy storage (layout in the module docstring).

    Args:
        capacity: rows kept; the oldest is overwritten once full.
        obs_spec: ``{key: (shape, dtype)}`` of one observation, e.g. ``{"state": ((64,), np.float32)}``.
        noise_shape: ``(H, A)``.
        extra_spec: additional per-row fields ``{name: (shape, dtype)}``.
        seed: seeds the sampling RNG.
        journal: optional path of an append-only journal mirroring every ``add``.
    """

    def __init__(
        self,
        capacity: int,
        obs_spec: FieldSpec,
        noise_shape: tuple[int, int] = (16, 7),
        *,
        extra_spec: FieldSpec | None = None,
        seed: int = 0,
        journal: str | Path | None = None,
    ) -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_spec = _norm_spec(obs_spec)
        self.noise_shape = (int(noise_shape[0]), int(noise_shape[1]))
        self.extra_spec = _norm_spec(extra_spec or {})
        reserved = {"z", "reward", "terminated", "truncated"}
        if reserved & set(self.extra_spec) or any("/" in k for k in self.extra_spec):
            raise ValueError(f"extra field names may not be {sorted(reserved)} or contain '/'")
        self.spec: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
        for k, s in self.obs_spec.items():
            self.spec[f"obs/{k}"] = s
            self.spec[f"next_obs/{k}"] = s
        self.spec["z"] = (self.noise_shape, np.dtype(np.float32))
        self.spec["reward"] = ((), np.dtype(np.float32))
        self.spec["terminated"] = ((), np.dtype(bool))
        self.spec["truncated"] = ((), np.dtype(bool))
        self.spec.update(self.extra_spec)
        self.data = {k: np.zeros((self.capacity, *shape), dtype) for k, (shape, dtype) in self.spec.items()}
        self.ptr = 0
        self.size = 0
        self.num_added = 0
        self.rng = np.random.default_rng(seed)
        self.journal = Journal(journal, self._header()) if journal is not None else None
        self.journal_dropped_bytes = 0

    def __len__(self) -> int:
        return self.size

    def _header(self) -> dict[str, Any]:
        def enc(spec: Mapping[str, tuple[tuple[int, ...], np.dtype]]) -> dict[str, Any]:
            return {k: [list(s), d.str] for k, (s, d) in spec.items()}

        return {"kind": type(self).__name__, "obs_spec": enc(self.obs_spec),
                "noise_shape": list(self.noise_shape), "extra_spec": enc(self.extra_spec)}

    # ---------------------------------------------------------------- writing
    def add(
        self,
        obs: Mapping[str, Any],
        z: Any,
        reward: float,
        next_obs: Mapping[str, Any],
        *,
        terminated: bool,
        truncated: bool,
        **extra: Any,
    ) -> None:
        """Append one transition (unbatched arrays: ``obs[key]`` has shape ``obs_spec[key]``)."""
        rows = self._rows(obs, z, reward, next_obs, terminated, truncated, extra)
        self.add_rows({k: np.expand_dims(v, 0) for k, v in rows.items()})

    def _rows(self, obs, z, reward, next_obs, terminated, truncated, extra) -> dict[str, np.ndarray]:
        missing = set(self.extra_spec) - set(extra)
        unknown = set(extra) - set(self.extra_spec)
        if missing or unknown:
            raise KeyError(f"extra fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        rows: dict[str, Any] = {}
        for k in self.obs_spec:
            for prefix, src in (("obs", obs), ("next_obs", next_obs)):
                if k not in src:
                    raise KeyError(f"{prefix} is missing key {k!r}; it has {sorted(src)}")
                rows[f"{prefix}/{k}"] = src[k]
        rows.update(z=z, reward=reward, terminated=terminated, truncated=truncated, **extra)
        return {k: np.asarray(v.detach().cpu() if torch.is_tensor(v) else v) for k, v in rows.items()}

    def add_rows(self, rows: Mapping[str, np.ndarray]) -> None:
        """Append N rows given as flat fields (``"obs/state": (N, ...)``, ``"z": (N, H, A)``, ...)."""
        if set(rows) != set(self.spec):
            raise KeyError(f"rows must have exactly the fields {sorted(self.spec)}, got {sorted(rows)}")
        n = None
        arrays = {}
        for k, (shape, dtype) in self.spec.items():
            a = np.asarray(rows[k])
            if a.shape[1:] != shape:
                raise ValueError(f"field {k!r}: expected rows of shape {shape}, got {a.shape[1:]}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"field {k!r} has {a.shape[0]} rows, others have {n}")
            if dtype.kind == "f" and not np.isfinite(a).all():
                raise ValueError(f"field {k!r} contains NaN or inf")
            arrays[k] = a.astype(dtype, copy=False)
        assert n is not None
        idx = (self.ptr + np.arange(n)) % self.capacity
        for k, a in arrays.items():
            self.data[k][idx] = a
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.num_added += n
        if self.journal is not None:
            self.journal.append(arrays)

    # ---------------------------------------------------------------- reading
    def sample(self, batch_size: int) -> dict[str, Any]:
        """``batch_size`` rows uniformly with replacement, as torch tensors (layout in module doc)."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty buffer")
        idx = self.rng.integers(0, self.size, size=int(batch_size))
        return self.gather(idx)

    def gather(self, idx: np.ndarray) -> dict[str, Any]:
        """Rows ``idx`` (in storage order) as a nested batch of torch tensors."""
        out: dict[str, Any] = {"obs": {}, "next_obs": {}}
        for k, arr in self.data.items():
            t = torch.from_numpy(arr[idx])
            if t.dtype == torch.bool:
                t = t.float()
            if "/" in k:
                prefix, key = k.split("/", 1)
                out[prefix][key] = t
            else:
                out[k] = t
        return out

    # ------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """Contents (first ``size`` rows), ring position, counters and RNG state."""
        return {
            "header": self._header(), "capacity": self.capacity, "ptr": self.ptr, "size": self.size,
            "num_added": self.num_added, "rng": self.rng.bit_generator.state,
            "data": {k: v[: self.size].copy() for k, v in self.data.items()},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; the field layout and capacity must match."""
        if state["header"] != self._header() or int(state["capacity"]) != self.capacity:
            raise ValueError("buffer state has a different layout or capacity")
        size = int(state["size"])
        for k in self.spec:
            self.data[k][:size] = np.asarray(state["data"][k])  # numpy, or tensors from a checkpoint
        self.ptr, self.size, self.num_added = int(state["ptr"]), size, int(state["num_added"])
        self.rng.bit_generator.state = state["rng"]

    def save(self, path: str | Path) -> None:
        """Write a ``.npz`` snapshot of :meth:`state_dict` (written to a temp file, then renamed)."""
        path = Path(path)
        state = self.state_dict()
        meta = {k: state[k] for k in ("header", "capacity", "ptr", "size", "num_added", "rng")}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, __meta__=np.array(json.dumps(meta)), **state["data"])
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path, **kwargs: Any) -> ReplayBuffer:
        """A buffer rebuilt from :meth:`save` output (``kwargs``: e.g. ``journal=``)."""
        with np.load(Path(path), allow_pickle=False) as f:
            meta = json.loads(str(f["__meta__"]))
            data = {k: f[k] for k in f.files if k != "__meta__"}
        buf = cls._from_header(meta["header"], meta["capacity"], **kwargs)
        buf.load_state_dict({**meta, "data": data})
        return buf

    @classmethod
    def _from_header(cls, header: Mapping[str, Any], capacity: int, **kwargs: Any) -> ReplayBuffer:
        def dec(spec: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
            return {k: (tuple(s), np.dtype(d)) for k, (s, d) in spec.items()}

        kind = {"ReplayBuffer": ReplayBuffer, "DemoBuffer": DemoBuffer}.get(header["kind"])
        if kind is None or not issubclass(kind, cls):
            raise TypeError(f"saved buffer is a {header['kind']}, cannot load it as {cls.__name__}")
        if kind is DemoBuffer:
            chunk_shape = dec(header["extra_spec"])["action_h"][0]
            return DemoBuffer(capacity, dec(header["obs_spec"]), tuple(header["noise_shape"]),
                              chunk_shape=chunk_shape, **kwargs)
        return kind(capacity, dec(header["obs_spec"]), tuple(header["noise_shape"]),
                    extra_spec=dec(header["extra_spec"]), **kwargs)

    @classmethod
    def from_journal(
        cls, path: str | Path, capacity: int, *, seed: int = 0, repair: bool = False, resume: bool = True
    ) -> ReplayBuffer:
        """Rebuild a buffer by replaying the journal at ``path``.

        ``repair=True`` truncates a torn final record (a crash mid-write) instead of raising, and
        reports it in ``buffer.journal_dropped_bytes``. With ``resume=True`` the new buffer keeps
        appending to the same journal.
        """
        header, records, dropped = read_journal(path, repair=repair)
        buf = cls._from_header(header, capacity, seed=seed)
        for rec in records:
            buf.add_rows(rec)
        buf.journal_dropped_bytes = dropped
        if resume:
            buf.journal = Journal(path, buf._header())
        return buf


class DemoBuffer(ReplayBuffer):
    """The UniSteer demo buffer: RL rows plus the human chunk and the inversion diagnostic.

    Extra fields: ``action_h: chunk_shape float32`` (the executed correction a^h, ``(H, A)``) and
    ``inversion_error: () float32`` (e.g. ``||G(s, hat z_h) - a^h||^2 / (H*A)``); ``z`` holds hat z_h
    in the actor's noise parametrisation (``(H, A)`` full, ``(1, A)`` tied), so ``chunk_shape``
    defaults to ``noise_shape`` but may differ.
    """

    def __init__(
        self,
        capacity: int,
        obs_spec: FieldSpec,
        noise_shape: tuple[int, int] = (16, 7),
        *,
        chunk_shape: tuple[int, int] | None = None,
        **kwargs: Any,
    ) -> None:
        chunk = tuple(int(d) for d in (chunk_shape if chunk_shape is not None else noise_shape))
        extra = {"action_h": (chunk, np.float32), "inversion_error": ((), np.float32)}
        super().__init__(capacity, obs_spec, noise_shape, extra_spec=extra, **kwargs)


def sample_mixed(
    online: ReplayBuffer, offline: ReplayBuffer, batch_size: int, offline_fraction: float
) -> dict[str, Any]:
    """A batch with ``round(batch_size * offline_fraction)`` rows from ``offline`` and the rest from
    ``online`` (RLPD's and HIL-SERL's symmetric sampling at 0.5); all from ``online`` while
    ``offline`` is empty or the fraction is 0. Only the fields both buffers have are returned."""
    if not 0.0 <= offline_fraction <= 1.0:
        raise ValueError(f"offline_fraction must be in [0, 1], got {offline_fraction}")
    n_off = int(round(batch_size * offline_fraction)) if len(offline) > 0 else 0
    if n_off == 0:
        return online.sample(batch_size)
    if n_off == batch_size:
        return offline.sample(batch_size)
    a, b = online.sample(batch_size - n_off), offline.sample(n_off)

    def cat(x: Any, y: Any) -> Any:
        if isinstance(x, dict):
            return {k: cat(x[k], y[k]) for k in x if k in y}
        return torch.cat([x, y], dim=0)

    return {k: cat(a[k], b[k]) for k in a if k in b}
