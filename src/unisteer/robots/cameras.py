"""Cameras for the real arm: OpenCV (``cv2.VideoCapture``, the ``[robot]`` extra, imported when a
camera is opened) and a fake one for tests.

A camera's ``read()`` returns one frame in the tasks' image layout: ``(size, size, 3)`` uint8 RGB
(the tasks' ``side`` and ``wrist`` images; ``size`` is the policy's ``image_size``, 84 by default).
The capture is centre-cropped to a square and resized with ``cv2.INTER_AREA``; OpenCV's BGR is
converted to RGB.

**A live camera is read on a grab thread** (:class:`GrabbedCamera`). ``cv2.VideoCapture`` queues
the frames the device sends, and a loop that reads one frame per chunk (every 0.53 s at 30 Hz and
16-step chunks) would get the oldest queued frame, not the current one; the grab thread reads
continuously and keeps only the latest frame with its timestamp, so ``read()`` returns what the
camera saw last and refuses a frame older than ``max_age_s`` (a stalled camera is a
:class:`RobotError`, not a silently stale observation). A video file is read directly (its
frames are the recording's, not the present's).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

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


class Camera(Protocol):
    """What the scene reads: ``read() -> (size, size, 3)`` uint8 RGB, ``close()``."""

    size: int

    def read(self) -> np.ndarray: ...

    def close(self) -> None: ...


class GrabbedCamera:
    """``camera`` read continuously on a daemon thread, keeping only its latest frame (module
    docstring).

    Args:
        camera: a blocking camera (``read()`` waits for the device's next frame).
        max_age_s: ``read()`` raises :class:`RobotError` when the latest frame is older than this
            (s, on ``clock``): the camera stalled.
        first_frame_s: how long ``read()`` waits for the first frame (s, wall time).
        clock: the timestamps' clock (``time.monotonic``; a test passes its own).
    """

    def __init__(self, camera: Camera, *, max_age_s: float = 0.5, first_frame_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic, name: str = "camera") -> None:
        if not max_age_s > 0 or not first_frame_s > 0:
            raise ValueError("GrabbedCamera: max_age_s and first_frame_s must be > 0")
        self.camera, self.size, self.name = camera, camera.size, name
        self.max_age_s, self.first_frame_s, self.clock = float(max_age_s), float(first_frame_s), clock
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._stamp = 0.0
        self.frames = 0  # frames grabbed
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab, name=f"unisteer-grab-{name}", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.read()
            except BaseException as err:  # noqa: BLE001 -- handed to the reader, which raises it
                with self._cond:
                    self._error = err
                    self._cond.notify_all()
                return
            with self._cond:
                self._frame, self._stamp = frame, self.clock()
                self.frames += 1
                self._cond.notify_all()

    def latest(self) -> tuple[np.ndarray, float, int]:
        """``(frame, timestamp on clock in s, frames grabbed so far)``, waiting up to
        ``first_frame_s`` for the first; :class:`RobotError` if the camera failed or none came."""
        with self._cond:
            self._cond.wait_for(lambda: self._frame is not None or self._error is not None,
                                timeout=self.first_frame_s)
            if isinstance(self._error, RobotError):
                raise RobotError(str(self._error)) from None  # it names the camera already
            if self._error is not None:
                raise RobotError(f"{self.name}: {self._error}") from None
            if self._frame is None:
                raise RobotError(f"{self.name}: no frame within {self.first_frame_s:g} s of opening")
            return self._frame, self._stamp, self.frames

    def wait_for_frames(self, n: int, timeout: float) -> bool:
        """Wait (up to ``timeout`` s) until ``n`` frames have been grabbed, or the camera failed."""
        with self._cond:
            return self._cond.wait_for(lambda: self.frames >= n or self._error is not None, timeout=timeout)

    def read(self) -> np.ndarray:
        """The latest frame; :class:`RobotError` if it is older than ``max_age_s``."""
        frame, stamp, _ = self.latest()
        age = self.clock() - stamp
        if age > self.max_age_s:
            raise RobotError(f"{self.name}: the latest frame is {age:.3f} s old (> {self.max_age_s:g} s): "
                             "the camera stalled")
        return frame

    def close(self) -> None:
        """Stop the thread (it ends after the read in progress, at most one frame period), then
        close the camera (not during a read: OpenCV's capture is not safe to release under one)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.camera.close()
