"""Write and read the LeRobotDataset v3.0 layout with pyarrow and ffmpeg (no lerobot import).

The layout (LeRobot's ``lerobot/datasets/utils.py``, ``CODEBASE_VERSION = "v3.0"``)::

    meta/info.json                                   codebase_version, fps, features, path templates
    meta/stats.json                                  {feature: {min, max, mean, std, count}}
    meta/tasks.parquet                               task (the pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode: length, tasks, the
                                                     frame range, the video time range, stats/*
    data/chunk-000/file-000.parquet                  one row per frame: every non-video feature +
                                                     timestamp, frame_index, episode_index, index,
                                                     task_index
    videos/<key>/chunk-000/file-000.mp4              every episode of camera <key>, back to back

Everything fits one chunk and one file per kind here (a run's buffers are far below LeRobot's 100 MB
data-file and 200 MB video-file limits; :func:`write_dataset` refuses more than ``chunks_size``
files, which never happens with one file). Vectors are ``fixed_size_list<float32>[n]`` (or the
feature's dtype), scalars plain columns: the Arrow types of ``datasets.Sequence(length=n)`` /
``Value``, the features LeRobot builds from ``info.json``.
Videos are H.264 (``libx264``, ``yuv420p``) from the ffmpeg that ``imageio-ffmpeg`` ships; LeRobot
writes AV1 by default and decodes both.

``pyarrow`` and ``imageio_ffmpeg`` are imported inside the functions that need them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
VIDEO_CODEC, PIX_FMT = "h264", "yuv420p"


@dataclass
class Feature:
    """One LeRobot feature: ``dtype`` (``float32``, ``int64``, ``bool``, ``video``), ``shape`` of
    one frame (``(n,)`` for a vector, ``(1,)`` for a scalar, ``(H, W, 3)`` for a video), ``names``."""

    dtype: str
    shape: tuple[int, ...]
    names: list[str] | None = None

    def info(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape), "names": self.names}


@dataclass
class Frames:
    """The frames of a dataset, episode after episode.

    Attributes:
        features: ``{key: Feature}`` without the index features (added by the writer).
        columns: ``{key: (N, *shape)}`` arrays for every feature (video: ``(N, H, W, 3) uint8``;
            a scalar feature may be ``(N,)``).
        episode_lengths: frames per episode, summing to ``N``.
        episode_tasks: the task string of each episode.
    """

    features: dict[str, Feature]
    columns: dict[str, np.ndarray]
    episode_lengths: list[int]
    episode_tasks: list[str]
    extra_info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = int(sum(self.episode_lengths))
        if len(self.episode_tasks) != len(self.episode_lengths) or min(self.episode_lengths, default=1) < 1:
            raise ValueError("one task per episode and every episode at least one frame")
        if set(self.columns) != set(self.features):
            raise ValueError(f"columns {sorted(self.columns)} != features {sorted(self.features)}")
        for key, ft in self.features.items():
            col = self.columns[key]
            if "/" in key or key in INDEX_FEATURES:
                raise ValueError(f"feature name {key!r} is reserved or contains '/'")
            want = (n, *ft.shape)
            if col.shape != want and not (ft.shape == (1,) and col.shape == (n,)):
                raise ValueError(f"feature {key!r}: expected {want}, got {col.shape}")

    @property
    def num_frames(self) -> int:
        return int(sum(self.episode_lengths))


def _stats(x: np.ndarray, *, image: bool = False) -> dict[str, Any]:
    """LeRobot's per-feature statistics over axis 0 (images: per channel of pixels / 255, shaped
    ``(3, 1, 1)``, as ``compute_stats`` gives them)."""
    n = int(x.shape[0])
    if image:
        px = x.astype(np.float64).reshape(n, -1, x.shape[-1]) / 255.0
        flat = px.reshape(-1, x.shape[-1])
        shape = (x.shape[-1], 1, 1)
        return {
            "min": flat.min(0).reshape(shape).tolist(),
            "max": flat.max(0).reshape(shape).tolist(),
            "mean": flat.mean(0).reshape(shape).tolist(),
            "std": flat.std(0).reshape(shape).tolist(),
            "count": [n],
        }
    v = x.astype(np.float64).reshape(n, -1)
    return {
        "min": v.min(0).tolist(),
        "max": v.max(0).tolist(),
        "mean": v.mean(0).tolist(),
        "std": v.std(0).tolist(),
        "count": [n],
    }


def _arrow_column(x: np.ndarray, ft: Feature) -> Any:
    import pyarrow as pa

    arrow_type = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}
    typ = arrow_type[ft.dtype]
    if ft.shape == (1,):
        return pa.array(np.asarray(x).reshape(-1), type=typ)
    width = int(np.prod(ft.shape))
    flat = pa.array(np.ascontiguousarray(x).reshape(-1), type=typ)
    return pa.FixedSizeListArray.from_arrays(flat, width)  # datasets' Sequence(length=n): pa.list_(t, n)


def _encode_video(path: Path, frames: np.ndarray, fps: float) -> None:
    """``frames: (N, H, W, 3) uint8`` -> an H.264 mp4 at ``fps`` (even H and W)."""
    import imageio_ffmpeg

    n, h, w, _ = frames.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_out=PIX_FMT,
        macro_block_size=2,
        output_params=["-crf", "10", "-g", "2"],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def write_dataset(root: str | Path, frames: Frames, *, fps: float, robot_type: str | None = None) -> dict:
    """Write ``frames`` as a LeRobotDataset v3.0 under ``root`` (which must not exist yet, or be
    empty). Returns the ``info.json`` dict. ``fps``: frames per second of the data."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    n = frames.num_frames
    lengths = np.asarray(frames.episode_lengths, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    episode_index = np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)
    frame_index = np.concatenate([np.arange(k, dtype=np.int64) for k in lengths])
    tasks = list(dict.fromkeys(frames.episode_tasks))
    task_of = {t: i for i, t in enumerate(tasks)}
    index_columns = {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": episode_index,
        "index": np.arange(n, dtype=np.int64),
        "task_index": np.repeat(np.array([task_of[t] for t in frames.episode_tasks], np.int64), lengths),
    }
    index_features = {
        "timestamp": Feature("float32", (1,)),
        "frame_index": Feature("int64", (1,)),
        "episode_index": Feature("int64", (1,)),
        "index": Feature("int64", (1,)),
        "task_index": Feature("int64", (1,)),
    }
    videos = [k for k, ft in frames.features.items() if ft.dtype == "video"]
    features = {**frames.features, **index_features}
    columns = {**frames.columns, **index_columns}

    # data/: every non-video feature
    names = [k for k in features if k not in videos]
    table = pa.table({k: _arrow_column(columns[k], features[k]) for k in names})
    data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, data_file)

    # videos/: one file per camera, the episodes back to back
    feature_info = {k: ft.info() for k, ft in features.items()}
    for key in videos:
        _encode_video(root / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0), columns[key], fps)
        h, w, c = frames.features[key].shape
        feature_info[key]["names"] = ["height", "width", "channels"]
        feature_info[key]["info"] = {
            "video.height": h,
            "video.width": w,
            "video.codec": VIDEO_CODEC,
            "video.pix_fmt": PIX_FMT,
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": c,
            "has_audio": False,
        }

    # meta/stats.json and the per-episode stats
    stats = {k: _stats(columns[k], image=k in videos) for k in features}
    ep_rows: dict[str, list[Any]] = {
        "episode_index": list(range(len(lengths))),
        "tasks": [[t] for t in frames.episode_tasks],
        "length": lengths.tolist(),
        "data/chunk_index": [0] * len(lengths),
        "data/file_index": [0] * len(lengths),
        "dataset_from_index": starts.tolist(),
        "dataset_to_index": (starts + lengths).tolist(),
    }
    for key in videos:
        ep_rows[f"videos/{key}/chunk_index"] = [0] * len(lengths)
        ep_rows[f"videos/{key}/file_index"] = [0] * len(lengths)
        ep_rows[f"videos/{key}/from_timestamp"] = (starts / fps).tolist()
        ep_rows[f"videos/{key}/to_timestamp"] = ((starts + lengths) / fps).tolist()
    per_episode = [
        {k: _stats(columns[k][s : s + m], image=k in videos) for k in features}
        for s, m in zip(starts, lengths, strict=True)
    ]
    for key in features:
        for stat in ("min", "max", "mean", "std", "count"):
            ep_rows[f"stats/{key}/{stat}"] = [
                np.asarray(ep[key][stat], np.float64).reshape(-1).tolist() for ep in per_episode
            ]
    ep_rows["meta/episodes/chunk_index"] = [0] * len(lengths)
    ep_rows["meta/episodes/file_index"] = [0] * len(lengths)
    ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(ep_rows), ep_file)

    # meta/tasks.parquet: LeRobot reads it with pandas, the task string as the index
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "creator": {"library": "pyarrow"},
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
    }
    tasks_table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks)})
    tasks_table = tasks_table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    pq.write_table(tasks_table, root / "meta" / "tasks.parquet")

    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(lengths),
        "total_frames": n,
        "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if videos else None,
        "features": feature_info,
        **frames.extra_info,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4) + "\n")
    return info


@dataclass
class Dataset:
    """A v3.0 dataset read back: ``info``, ``stats``, ``tasks`` (``task_index -> task``), the
    ``episodes`` rows and the ``data`` rows as ``{column: array}``, and the decoded ``videos``
    ``{key: (N, H, W, 3) uint8}``."""

    info: dict[str, Any]
    stats: dict[str, Any]
    tasks: dict[int, str]
    episodes: dict[str, list[Any]]
    data: dict[str, np.ndarray]
    videos: dict[str, np.ndarray]


def _decode_video(path: Path) -> np.ndarray:
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)


def read_dataset(root: str | Path) -> Dataset:
    """Read a dataset written by :func:`write_dataset` (or any single-file v3.0 dataset)."""
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    stats = json.loads((root / "meta" / "stats.json").read_text())
    t = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
    tasks = dict(zip(t["task_index"], t["task"], strict=True))
    episodes = pq.read_table(root / EPISODES_PATH.format(chunk_index=0, file_index=0)).to_pydict()
    table = pq.read_table(root / info["data_path"].format(chunk_index=0, file_index=0))
    data = {}
    for key in table.column_names:
        ft = info["features"][key]
        col = table.column(key).to_pylist()
        data[key] = np.asarray(col, dtype=ft["dtype"]).reshape(
            len(col), *([] if ft["shape"] == [1] else ft["shape"])
        )
    videos = {
        key: _decode_video(root / info["video_path"].format(video_key=key, chunk_index=0, file_index=0))
        for key, ft in info["features"].items()
        if ft["dtype"] == "video"
    }
    return Dataset(info, stats, tasks, episodes, data, videos)


def check_dataset(ds: Dataset) -> list[str]:
    """The ways ``ds`` breaks the v3.0 layout's invariants (empty list: none): the totals, the
    episodes' frame ranges, the index columns, the timestamps at ``1/fps``, and one video frame
    per data row."""
    problems = []
    info, n = ds.info, len(ds.data["index"])
    if info["codebase_version"] != CODEBASE_VERSION:
        problems.append(f"codebase_version {info['codebase_version']}")
    if info["total_frames"] != n or info["total_episodes"] != len(ds.episodes["episode_index"]):
        problems.append("totals do not match the data")
    if not np.array_equal(ds.data["index"], np.arange(n)):
        problems.append("index is not 0..N-1")
    for e, (a, b, length) in enumerate(
        zip(
            ds.episodes["dataset_from_index"],
            ds.episodes["dataset_to_index"],
            ds.episodes["length"],
            strict=True,
        )
    ):
        rows = ds.data["episode_index"][a:b]
        if (
            b - a != length
            or not (rows == e).all()
            or not np.array_equal(ds.data["frame_index"][a:b], np.arange(length))
        ):
            problems.append(f"episode {e}: frame range or indices wrong")
        ts = ds.data["timestamp"][a:b]
        if np.abs(ts - np.arange(length) / info["fps"]).max() > 1e-4:
            problems.append(f"episode {e}: timestamps not at 1/fps")
    for key, frames in ds.videos.items():
        if len(frames) != n:
            problems.append(f"video {key}: {len(frames)} frames for {n} rows")
    missing = set(info["features"]) - set(ds.data) - set(ds.videos)
    if missing:
        problems.append(f"features without data: {sorted(missing)}")
    return problems


def column_names(prefix: str, steps: int, names: Sequence[str]) -> list[str]:
    """``["t0.x", "t0.y", ..., "t{steps-1}.gripper"]``: names of a flattened ``(steps, len(names))``."""
    return [f"{prefix}{k}.{n}" for k in range(steps) for n in names]


def as_columns(rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``(N, a, b)`` arrays flattened to ``(N, a*b)`` (vectors stay)."""
    return {k: v.reshape(len(v), -1) if v.ndim > 2 else v for k, v in rows.items()}
