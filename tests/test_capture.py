"""Recording a live source: every frame the camera delivers, saved as a contract recording."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from tracker.io.capture import FrameCapture, timestamped_path
from tracker.io.recording import Intrinsics, RecordingError, load_recording, save_recording
from tracker.io.sources import DeviceFrame, replay_source

CAMERA = Intrinsics(100.0, 101.0, 3.5, 2.5, 8, 6)
META = {"sensor": "test camera", "fps": 50.0, "source": "live capture"}


def test_a_capture_keeps_every_frame_the_camera_delivered(tmp_path: Path) -> None:
    depth = (np.arange(12, dtype=np.uint16) + 500)[:, None, None] * np.ones((1, 6, 8), np.uint16)
    amplitude = depth // 2
    save_recording(tmp_path / "r.npz", depth, CAMERA, np.arange(12) / 200.0,
                   {"sensor": "x", "fps": 200, "source": "t"}, amplitude=amplitude)  # fmt: skip
    live = replay_source(tmp_path / "r.npz", loop=True, queue_size=1)
    capture = FrameCapture(live.intrinsics, META)
    live.tap = capture.add  # nobody takes frames from the queue: the capture still gets them all
    while len(capture) < 20:
        live.latest(timeout=1.0)
    live.tap = None
    live.close()
    saved = load_recording(capture.save(tmp_path / "out.npz"))
    n = len(saved)
    assert n >= 20 and saved.intrinsics == CAMERA and saved.meta["sensor"] == "test camera"
    assert saved.meta["frames_skipped"] == 0
    came = (int(saved.depth[0, 0, 0]) - 500 + np.arange(n)) % 12  # from where the tap was set on
    np.testing.assert_array_equal(saved.depth, depth[came])  # none missing, round the loop
    np.testing.assert_array_equal(saved.amplitude, amplitude[came])
    np.testing.assert_allclose(np.diff(saved.timestamps), 1 / 200.0)  # on across the loop


def test_frames_out_of_order_or_over_the_limit_are_left_out(tmp_path: Path) -> None:
    image = np.full((6, 8), 1000, np.uint16)
    capture = FrameCapture(CAMERA, META, limit_bytes=3 * image.nbytes)
    for t in (0.0, 0.1, 0.1, 0.05, 0.2, 0.3):
        capture.add(DeviceFrame(image, t))
    assert len(capture) == 3 and capture.skipped == 3 and capture.full
    saved = load_recording(capture.save(tmp_path / "out.npz"))
    assert list(saved.timestamps) == [0.0, 0.1, 0.2] and saved.meta["frames_skipped"] == 3
    with pytest.raises(RecordingError, match="'depth' holds 0 frames"):
        FrameCapture(CAMERA, META).save(tmp_path / "empty.npz")
    assert not (tmp_path / "empty.npz").exists()


def test_capture_names_carry_the_time_and_never_overwrite(tmp_path: Path) -> None:
    when = datetime(2024, 5, 6, 7, 8, 9)
    first = timestamped_path(tmp_path, now=when)
    assert first == tmp_path / "live-20240506-070809.npz"
    first.write_bytes(b"")
    assert timestamped_path(tmp_path, now=when) == tmp_path / "live-20240506-070809-2.npz"
