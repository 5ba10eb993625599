"""Cameras: OpenCV's real capture path on a video file it wrote, and the fake camera."""

from __future__ import annotations

import numpy as np
import pytest

from unisteer.robots import RobotError
from unisteer.robots.cameras import FakeCamera, OpenCVCamera


def test_opencv_camera_reads_square_rgb_frames_from_a_capture(tmp_path):
    cv2 = pytest.importorskip("cv2")
    path = str(tmp_path / "cam.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    assert writer.isOpened()
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, :32] = (255, 0, 0)  # BGR blue on the left
    frame[:, 32:] = (0, 0, 255)  # BGR red on the right
    for _ in range(3):
        writer.write(frame)
    writer.release()
    cam = OpenCVCamera(path, size=16)
    try:
        img = cam.read()
        assert img.shape == (16, 16, 3) and img.dtype == np.uint8
        # the centre 48x48 square, resized, in RGB: blue left, red right
        np.testing.assert_allclose(img[8, 2].astype(int), [0, 0, 255], atol=40)
        np.testing.assert_allclose(img[8, 13].astype(int), [255, 0, 0], atol=40)
        cam.read(), cam.read()
        with pytest.raises(RobotError, match="no frame \\(after 3 frames\\)"):
            cam.read()
    finally:
        cam.close()


def test_opencv_camera_that_cannot_open_is_a_one_line_robot_error(tmp_path):
    pytest.importorskip("cv2")
    with pytest.raises(RobotError, match="cannot open") as err:
        OpenCVCamera(str(tmp_path / "missing.avi"))
    assert "\n" not in str(err.value)


def test_fake_camera():
    cam = FakeCamera(size=8, fail_after=2)
    assert cam.read().max() == 0 and cam.read().min() == 1
    with pytest.raises(RobotError):
        cam.read()
    with pytest.raises(ValueError, match="expected"):
        FakeCamera(size=8, frame_fn=lambda i: np.zeros((4, 4, 3))).read()


class Gate:
    """A fake camera's frame source that yields one frame per ``release()``: the test decides when
    the camera 'sees' a frame, so nothing depends on the machine's speed."""

    def __init__(self) -> None:
        import threading

        self.sem = threading.Semaphore(0)
        self.unblocked = False

    def release(self, n: int = 1) -> None:
        for _ in range(n):
            self.sem.release()

    def free(self) -> None:
        """From now on every read returns at once (so the grab thread can see its stop)."""
        self.unblocked = True
        self.sem.release()

    def frame(self, i: int) -> np.ndarray:
        if not self.unblocked:
            self.sem.acquire()
        return np.full((8, 8, 3), i % 256, np.uint8)


def _grabbed(gate, **kw):
    from unisteer.robots.cameras import GrabbedCamera

    return GrabbedCamera(FakeCamera(size=8, frame_fn=gate.frame, fail_after=kw.pop("fail_after", None)), **kw)


def test_a_grabbed_camera_returns_the_latest_frame_not_the_oldest():
    gate = Gate()
    cam = _grabbed(gate, clock=lambda: 0.0)
    try:
        gate.release(3)
        assert cam.wait_for_frames(3, timeout=10.0)
        assert int(cam.read()[0, 0, 0]) == 2  # the third frame: the ones before it are dropped
        frame, stamp, count = cam.latest()
        assert count == 3 and stamp == 0.0 and frame.shape == (8, 8, 3)
    finally:
        gate.free()  # the pending read returns
        cam.close()
    cam._thread.join(timeout=60.0)  # close() waited 2 s; a loaded host may need longer
    assert not cam._thread.is_alive()


def test_a_stalled_camera_and_a_failed_one_are_robot_errors():
    gate, now = Gate(), [0.0]
    cam = _grabbed(gate, clock=lambda: now[0], max_age_s=0.5)
    try:
        gate.release()
        assert cam.wait_for_frames(1, timeout=10.0)
        now[0] = 0.4
        cam.read()  # 0.4 s old: fine
        now[0] = 0.6
        with pytest.raises(RobotError, match="0.600 s old .* stalled"):
            cam.read()
    finally:
        gate.free()
        cam.close()
    gate = Gate()
    cam = _grabbed(gate, fail_after=1)
    try:
        gate.release()
        assert cam.wait_for_frames(2, timeout=10.0)  # returns on the failure of the second read
        with pytest.raises(RobotError, match="no frame \\(after 1 frames\\)"):
            cam.read()
    finally:
        cam.close()


def test_a_grabbed_camera_that_never_sends_a_frame_says_so():
    gate = Gate()
    cam = _grabbed(gate, first_frame_s=0.05)
    try:
        with pytest.raises(RobotError, match="no frame within 0.05 s"):
            cam.read()
    finally:
        gate.free()
        cam.close()
