"""Demonstration episode store: one parquet file per episode plus an atomically replaced manifest.

Layout of a store directory (default ``runs/demos/<task>/``)::

    manifest.json             # the source of truth: which episodes exist, and their metadata
    episode_000000.parquet    # one file per completed episode
    episode_000001.parquet

Each episode file is written to a temporary name and renamed, then the manifest is rewritten the
same way, so a crash loses at most the episode in progress; files that the manifest does not list
are ignored (an append that would replace such a file moves it aside first, to
``<name>.aside-<i>``). Readable without unisteer (``pyarrow.parquet.read_table`` /
``pandas.read_parquet``).

Integrity (format ``unisteer-demos/2``): the manifest is sealed with ``"crc32"``
(:func:`unisteer.files.seal`), and each episode entry records its file's size (``bytes``) and the
zlib.crc32 of every ``block_bytes`` block of it (``block_crc32``: 8 hex digits a block). Reading
checks both and raises :class:`DemoStoreError` (a user error: one line, exit 2) naming the file and
the byte offset of the damage (where a cut-short file ends, the first block that fails its
checksum, where the manifest stops parsing); nothing is ever rewritten or removed to "repair" a
store, and a store whose manifest does not check is never appended to. Stores of format
``unisteer-demos/1`` (no checksums) are still read, and appended to in their own format.

Episode file columns (one row per control step ``t``):
    step (int32), state (fixed_size_list<float32>[D]: the full state vector observed before the
    action — proprio 7 + object features), action (fixed_size_list<float32>[7]), reward (float32),
    terminated (bool), truncated (bool); in image mode also side and wrist
    (fixed_size_list<uint8>[S*S*3], row-major (S, S, 3) RGB).
"""

from __future__ import annotations

import json
import os
import sys
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from unisteer.errors import UserError, one_line
from unisteer.files import parse_json, seal, side_path, unseal, write_atomic

FORMAT = "unisteer-demos/2"
FORMAT_V1 = "unisteer-demos/1"
MANIFEST = "manifest.json"
IMAGE_KEYS = ("side", "wrist")
BLOCK_BYTES = 4096
"""Bytes per checksummed block of an episode file (the resolution of a corruption's offset)."""


class DemoStoreError(UserError, ValueError):
    """A damaged or mismatched demo store: the message names the file (and the byte offset)."""


@dataclass
class Episode:
    """One demonstration.

    Attributes:
        states: ``(T, D)`` float32 full state vectors (observed before each action).
        actions: ``(T, 7)`` float32 absolute targets.
        rewards: ``(T,)`` float32.
        images: ``name -> (T, S, S, 3)`` uint8 (image-mode stores only).
        meta: the manifest entry (index, seed, placement, length, success, ...).
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)


def block_crcs(data: bytes, block: int = BLOCK_BYTES) -> str:
    """zlib.crc32 of each ``block``-byte block of ``data`` (the last one may be shorter), as 8 hex
    digits a block, concatenated (compact in the manifest: 2 KiB per MiB of episode file)."""
    return "".join(f"{zlib.crc32(data[i : i + block]):08x}" for i in range(0, max(len(data), 1), block))


def _read_manifest(path: Path) -> dict[str, Any]:
    """The manifest at ``path``, checked (:class:`DemoStoreError` naming the byte offset where it
    stops parsing, an unknown format, or a version-2 checksum mismatch); never rewritten."""
    try:
        manifest = parse_json(path, path.read_bytes())
    except ValueError as err:
        raise DemoStoreError(str(err)) from None
    fmt = manifest.get("format") if isinstance(manifest, dict) else None
    if fmt == FORMAT_V1:
        return manifest
    if fmt != FORMAT:
        raise DemoStoreError(f"{path}: not a {FORMAT} manifest (format {fmt!r})")
    body = unseal(manifest)
    if body is None:
        raise DemoStoreError(f"{path}: checksum mismatch (the manifest is damaged or was edited); "
                             "the store was left as it is")
    return body


def _fixed_list(array: np.ndarray, value_type: pa.DataType) -> pa.FixedSizeListArray:
    flat = array.reshape(len(array), -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel(), type=value_type), flat.shape[1])


class DemoStore:
    """Append-only episode store in ``root`` (created if missing)."""

    def __init__(self, root: str | os.PathLike[str], *, header: dict[str, Any] | None = None) -> None:
        self.root = Path(root)
        path = self.root / MANIFEST
        if path.exists():
            self.manifest = _read_manifest(path)
            for key, value in (header or {}).items():
                if self.manifest.get(key) != value:
                    raise DemoStoreError(
                        f"{path}: existing store has {key}={self.manifest.get(key)!r}, asked for {value!r}"
                    )
        else:
            if header is None:
                raise DemoStoreError(f"no demo store at {self.root} ({MANIFEST} missing)")
            self.root.mkdir(parents=True, exist_ok=True)
            self.manifest = {"format": FORMAT, **header, "block_bytes": BLOCK_BYTES, "attempts": 0,
                             "episodes": []}
            self._write_manifest()

    @property
    def version(self) -> int:
        """2 for a checksummed store, 1 for one written before the checksums."""
        return 1 if self.manifest["format"] == FORMAT_V1 else 2

    @property
    def episodes(self) -> list[dict[str, Any]]:
        """Manifest entries of the stored episodes."""
        return self.manifest["episodes"]

    def _write_manifest(self) -> None:
        manifest = seal(self.manifest) if self.version == 2 else self.manifest
        write_atomic(self.root / MANIFEST, json.dumps(manifest, indent=1))

    def episode_bytes(self, entry: dict[str, Any]) -> bytes:
        """The bytes of the episode file of manifest ``entry``, checked against its size and block
        checksums (version 2); :class:`DemoStoreError` naming the file and the byte offset."""
        path = self.root / entry["file"]
        if not path.is_file():
            raise DemoStoreError(f"{path}: missing (the manifest lists episode {entry['index']})")
        data = path.read_bytes()
        if self.version == 1:
            return data
        if len(data) != entry["bytes"]:
            raise DemoStoreError(f"{path}: {len(data)} bytes but the manifest recorded {entry['bytes']} "
                                 f"(it differs from byte {min(len(data), entry['bytes'])}); "
                                 "the store was left as it is")
        block = int(self.manifest["block_bytes"])
        got, want = block_crcs(data, block), entry["block_crc32"]
        for i in range(len(got) // 8):
            if got[8 * i : 8 * i + 8] != want[8 * i : 8 * i + 8]:
                end = min(len(data), (i + 1) * block)
                raise DemoStoreError(f"{path}: corrupt bytes in {i * block}..{end} (block checksum "
                                     "mismatch); the store was left as it is")
        return data

    def verify(self) -> None:
        """Check every listed episode file (:meth:`episode_bytes`; :class:`DemoStoreError` at the
        first damage)."""
        for entry in self.episodes:
            self.episode_bytes(entry)

    def note_attempt(self) -> int:
        """Reserve the next attempt index (persisted with the next append)."""
        index = int(self.manifest["attempts"])
        self.manifest["attempts"] = index + 1
        return index

    def append(self, episode: Episode) -> dict[str, Any]:
        """Write one episode file, then the manifest. Returns its manifest entry."""
        index = len(self.episodes)
        name = f"episode_{index:06d}.parquet"
        n = len(episode)
        last = np.arange(n) == n - 1
        success = bool(episode.meta.get("success"))
        columns: dict[str, pa.Array] = {
            "step": pa.array(np.arange(n, dtype=np.int32)),
            "state": _fixed_list(np.asarray(episode.states, np.float32), pa.float32()),
            "action": _fixed_list(np.asarray(episode.actions, np.float32), pa.float32()),
            "reward": pa.array(np.asarray(episode.rewards, np.float32)),
            "terminated": pa.array(last & success),
            "truncated": pa.array(last & (not success)),
        }
        for key, frames in episode.images.items():
            columns[key] = _fixed_list(np.asarray(frames, np.uint8), pa.uint8())
        table = pa.table(columns)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        data = sink.getvalue().to_pybytes()
        path = self.root / name
        if path.exists():  # not in the manifest (a crash before the manifest was written): keep it
            side = side_path(path, "aside")
            os.replace(path, side)
            print(f"{path}: not listed in {MANIFEST}; moved to {side.name}", file=sys.stderr)
        write_atomic(path, data)
        entry = {**episode.meta, "index": index, "file": name, "length": n}
        if self.version == 2:
            entry.update(bytes=len(data), block_crc32=block_crcs(data, int(self.manifest["block_bytes"])))
        self.episodes.append(entry)
        self._write_manifest()
        return entry


def load_episodes(path: str | os.PathLike[str]) -> list[Episode]:
    """Read every episode listed in ``path/manifest.json`` (in order), each checked against the
    manifest (:class:`DemoStoreError` naming the file and the byte offset of any damage)."""
    store = DemoStore(path)
    size = store.manifest.get("image_size")
    out = []
    for entry in store.episodes:
        data = store.episode_bytes(entry)
        try:
            table = pq.read_table(pa.BufferReader(data))
        except (pa.ArrowException, OSError) as err:
            raise DemoStoreError(f"{store.root / entry['file']}: unreadable parquet ({one_line(err)}); "
                                 "the store was left as it is") from None
        n = table.num_rows

        def column(
            name: str, dtype: type, shape: tuple[int, ...], table: pa.Table = table, n: int = n
        ) -> np.ndarray:
            values = table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)
            return values.astype(dtype).reshape((n, *shape))

        images = {}
        for key in IMAGE_KEYS:
            if key in table.column_names:
                images[key] = column(key, np.uint8, (size, size, 3))
        out.append(
            Episode(
                states=column("state", np.float32, (store.manifest["state_dim"],)),
                actions=column("action", np.float32, (7,)),
                rewards=table.column("reward").to_numpy().astype(np.float32),
                images=images,
                meta=dict(entry),
            )
        )
    return out


def chunk_dataset(episodes: Sequence[Episode], horizon: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Every (state, next-``horizon``-actions) pair of ``episodes``.

    Returns:
        states: ``(N, D)`` float32, N = total steps over all episodes.
        action_chunks: ``(N, horizon, 7)`` float32; past an episode's end the last action repeats.
    """
    if horizon < 1:
        raise ValueError("horizon must be >= 1")
    if not episodes:
        raise ValueError("no episodes")
    states, chunks = [], []
    for ep in episodes:
        n = len(ep)
        if n == 0:
            continue
        idx = np.minimum(np.arange(n)[:, None] + np.arange(horizon)[None, :], n - 1)  # (n, H)
        states.append(np.asarray(ep.states, np.float32))
        chunks.append(np.asarray(ep.actions, np.float32)[idx])
    return np.concatenate(states), np.concatenate(chunks)


def record_demos(
    task: str,
    n: int,
    out_dir: str | os.PathLike[str],
    *,
    seed: int = 0,
    obs_mode: str = "state",
    image_size: int = 84,
    shift: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
    expert_kwargs: dict[str, Any] | None = None,
    speed_jitter: float = 0.0,
) -> DemoStore:
    """Record ``n`` successful expert episodes from the ID region and append them to the store.

    Attempt ``k`` (counted over the store's whole life, so appending continues the seed sequence)
    resets with seed ``seed + k``; the placement is drawn from the ID region with that seed.
    Failed attempts are not stored (their seeds are listed in the manifest). With
    ``speed_jitter = j`` each episode's expert speed is scaled by ``1 + U(-j, j)`` (seeded by the
    episode), and ``expert_kwargs["action_noise"]`` gets a fresh noise stream per episode: the
    variety of a human demonstrator rather than one scripted motion.
    """
    from unisteer.envs.experts import make_expert
    from unisteer.envs.registry import make

    if n < 0:
        raise ValueError("n must be >= 0")
    if not 0.0 <= speed_jitter < 1.0:
        raise ValueError(f"speed_jitter must be in [0, 1), got {speed_jitter}")
    expert_kwargs = dict(expert_kwargs or {})
    env = make(task, obs_mode=obs_mode, shift=shift, image_size=image_size)
    header = {
        "task": task,
        "obs_mode": obs_mode,
        "image_size": image_size if obs_mode == "image" else None,
        "state_dim": env.state_dim,
        "action_dim": 7,
        "shift": shift,
        "shift_scale": env.config.shift_scale if shift else 0.0,
        "control_hz": env.config.control_hz,
        "seed": seed,
        "expert": expert_kwargs,
        "speed_jitter": speed_jitter,
    }
    store = DemoStore(out_dir, header=header)
    store.verify()  # a damaged store is never appended to
    store.manifest.setdefault("failed_seeds", [])
    limit = max_attempts if max_attempts is not None else max(10, 3 * n)
    done = attempts = 0
    bar = tqdm(total=n, desc=f"demos {task}", disable=not progress)
    while done < n:
        if attempts >= limit:
            raise RuntimeError(f"{task}: only {done}/{n} successful demos after {attempts} attempts")
        attempts += 1
        ep_seed = seed + store.note_attempt()
        # Human-like variety: each episode's demonstrator moves at its own pace (and, with
        # action_noise, its own noise stream), so the demonstrations are not one scripted motion.
        style = np.random.default_rng([seed, ep_seed])
        speed = float(expert_kwargs.get("speed", 1.0)) * (1.0 + speed_jitter * style.uniform(-1.0, 1.0))
        expert = make_expert(task, **{**expert_kwargs, "speed": speed, "seed": ep_seed})
        episode = _rollout(env, expert, ep_seed)
        episode.meta["expert_speed"] = speed
        if episode.meta["success"]:
            store.append(episode)
            done += 1
            bar.update(1)
        else:
            store.manifest["failed_seeds"].append(ep_seed)
    bar.close()
    env.close()
    return store


def _rollout(env: Any, expert: Any, seed: int) -> Episode:
    obs, _ = env.reset(seed=seed)
    episode = expert_episode(env, expert, obs)
    episode.meta = {"seed": seed, "placement": dict(env.placement), "success": episode.meta["success"]}
    return episode


def expert_episode(env: Any, expert: Any, obs: Mapping[str, Any]) -> Episode:
    """Let ``expert`` (reset here) drive ``env`` from its current state until the episode ends.

    ``obs`` is the environment's current observation; the cameras found in it (:data:`IMAGE_KEYS`,
    image mode) are recorded too. The episode holds the state vector ``(T, D)`` and the frames
    ``(T, S, S, 3)`` observed before each action, the actions ``(T, 7)`` and rewards ``(T,)``;
    ``meta`` is ``{"success": terminated}`` (the task was solved rather than timed out).
    """
    expert.reset(env)
    states, actions, rewards = [], [], []
    images: dict[str, list[np.ndarray]] = {k: [] for k in IMAGE_KEYS if k in obs}
    while True:
        states.append(env.state_vector())
        for key in images:
            images[key].append(obs[key])
        action = expert.act(env)
        obs, reward, terminated, truncated, _ = env.step(action)
        actions.append(action)
        rewards.append(reward)
        if terminated or truncated:
            break
    return Episode(
        states=np.stack(states).astype(np.float32),
        actions=np.stack(actions).astype(np.float32),
        rewards=np.asarray(rewards, np.float32),
        images={k: np.stack(v) for k, v in images.items()},
        meta={"success": bool(terminated)},
    )
