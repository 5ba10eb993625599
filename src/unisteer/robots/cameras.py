"""Cameras for the real arm: OpenCV (``cv2.VideoCapture``, the ``[robot]`` extra, imported when a
camera is opened) and a fake one for tests.

A camera's ``read()`` returns one frame in the tasks' image layout: ``(size, size, 3)`` uint8 RGB
(the tasks' ``side`` and ``wrist`` images; ``size`` is the policy's ``image_size``, 84 by default).
The capture is centre-cropped to a square and resized with ``cv2.INTER_AREA``; OpenCV's BGR is
converted to RGB.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from unisteer.robots.protocol import RobotError


def square_rgb(frame_bgr: np.ndarray, size: int, cv2: Any) -> np.ndarray:
    """A BGR frame ``(H, W, 3)`` uint8 -> its centre square resized to ``(size, size, 3)`` uint8 RGB."""
    h, w = frame_bgr.shape[:2]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    crop = frame_bgr[top:top + s, left:left + s]
    if s != size:
        crop = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(crop[:, :, ::-1])


class OpenCVCamera:
    """``cv2.VideoCapture(source)``: a device index (``0`` = ``/dev/video0``), a device path or a
    video file. ``width``/``height``/``fps`` are requested from the device (the driver may pick
    the nearest mode it has). ``read()``: ``(size, size, 3)`` uint8 RGB; :class:`RobotError` when no
    frame comes (unplugged, end of file)."""

    def __init__(self, source: int | str = 0, *, size: int = 84, width: int | None = 640,
                 height: int | None = 480, fps: float | None = 30.0) -> None:
        if size < 8:
            raise ValueError(f"OpenCVCamera: size must be >= 8, got {size}")
        import cv2  # the [robot] extra (opencv-python-headless)

        self._cv2 = cv2
        self.source, self.size = source, int(size)
        self.cap = cv2.VideoCapture(source)
        if not self.cap.isOpened():
            raise RobotError(f"camera {source!r}: cannot open it (plugged in? index/path right? "
                             "`v4l2-ctl --list-devices` lists them)")
        if isinstance(source, int):  # a device: ask for the mode (a file has its own)
            for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                                (cv2.CAP_PROP_FPS, fps)):
                if value is not None:
                    self.cap.set(prop, value)
        self.frames = 0

    def read(self) -> np.ndarray:
        ok, frame = self.cap.read()
        if not ok or frame is None:
            raise RobotError(f"camera {self.source!r}: no frame (after {self.frames} frames)")
        self.frames += 1
        return square_rgb(frame, self.size, self._cv2)

    def close(self) -> None:
        self.cap.release()


class FakeCamera:
    """A camera for tests: ``read()`` returns ``frame_fn(i)`` for the i-th read (default: a uniform
    image whose value is ``i % 256``), ``(size, size, 3)`` uint8; ``fail_after`` reads, it raises
    :class:`RobotError` as an unplugged camera does."""

    def __init__(self, size: int = 84, frame_fn: Callable[[int], np.ndarray] | None = None,
                 fail_after: int | None = None) -> None:
        self.size = size
        self.frame_fn = frame_fn
        self.fail_after = fail_after
        self.frames = 0

    def read(self) -> np.ndarray:
        if self.fail_after is not None and self.frames >= self.fail_after:
            raise RobotError(f"fake camera: no frame (after {self.frames} frames)")
        i = self.frames
        self.frames += 1
        if self.frame_fn is not None:
            frame = np.asarray(self.frame_fn(i), dtype=np.uint8)
        else:
            frame = np.full((self.size, self.size, 3), i % 256, dtype=np.uint8)
        if frame.shape != (self.size, self.size, 3):
            raise ValueError(f"fake camera: frame_fn gave {frame.shape}, "
                             f"expected {(self.size, self.size, 3)}")
        return frame

    def close(self) -> None:
        pass
