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
