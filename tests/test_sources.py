"""Frame sources: recordings, PNG folders, and live devices that must never block the consumer."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from helpers import wait_until

from tracker.io.realsense import RealSenseDevice, realsense_source
from tracker.io.recording import Intrinsics, load_recording, save_recording
from tracker.io.sources import (
    DeviceFrame,
    LiveSource,
    PngFolderSource,
    RecordingSource,
    ReplayDevice,
    SourceError,
    replay_source,
)

CAMERA = Intrinsics(100.0, 101.0, 3.5, 2.5, 8, 6)


def test_recording_source_yields_its_frames_in_metres(tmp_path: Path) -> None:
    depth = np.arange(3 * 6 * 8, dtype=np.uint16).reshape(3, 6, 8) + 1000
    meta = {"sensor": "x", "fps": 10, "source": "t"}
    save_recording(tmp_path / "r.npz", depth, CAMERA, [0.0, 0.1, 0.2], meta)
    frames = list(RecordingSource(tmp_path / "r.npz"))
    assert [f.index for f in frames] == [0, 1, 2] and frames[2].time == pytest.approx(0.2)
    np.testing.assert_allclose(frames[1].depth, depth[1] / 1000.0, rtol=1e-6)


def test_png_folder_source_reads_frames_lazily(tmp_path: Path) -> None:
    for i in range(3):
        assert cv2.imwrite(str(tmp_path / f"{i:04d}.png"), np.full((6, 8), 2000 + i, np.uint16))
    source = PngFolderSource(tmp_path, intrinsics="100,101,3.5,2.5", fps=20)
    frames = iter(source)
    first = next(frames)
    (tmp_path / "0002.png").unlink()  # not read yet, so its loss shows only when reached
    assert first.intrinsics == CAMERA and first.depth[0, 0] == pytest.approx(2.0)
    assert next(frames).time == pytest.approx(0.05)
    with pytest.raises(ValueError, match="0002.png is missing"):
        next(frames)


class FakeDevice:
    """Frames on demand: each read waits `delay` s; `hang` blocks reads until released."""

    def __init__(self, n: int | None = None, delay: float = 0.0, fail_at: int | None = None) -> None:
        self.n, self.delay, self.fail_at = n, delay, fail_at
        self.count = 0
        self.hang = threading.Event()
        self.blocked = threading.Event()
        self.release = threading.Event()
        self.stopped = False

    def start(self) -> Intrinsics:
        return CAMERA

    def read(self) -> DeviceFrame | None:
        time.sleep(self.delay)
        if self.hang.is_set():
            self.blocked.set()
            self.release.wait()
            raise RuntimeError("device unplugged")
        if self.fail_at is not None and self.count == self.fail_at:
            raise RuntimeError("USB error")
        if self.n is not None and self.count >= self.n:
            return None
        self.count += 1
        return DeviceFrame(np.full((6, 8), self.count, np.uint16), time=self.count / 30)

    def stop(self) -> None:
        self.stopped = True
        self.release.set()


def test_live_source_hands_out_the_newest_frame_and_drops_old_ones() -> None:
    device = FakeDevice(n=50)
    source = LiveSource(device, queue_size=2)
    try:
        assert wait_until(lambda: not source.reading)  # all 50 read
        frame = source.latest(timeout=1.0)
        assert frame is not None and frame.index == 49 and frame.depth[0, 0] == pytest.approx(0.050)
        assert source.dropped >= 47  # the consumer never looked, so older frames went
        assert source.latest(timeout=0.05) is None and source.ended
        assert list(source) == []
    finally:
        source.close()
    assert device.stopped


def test_iterating_a_live_source_yields_frames_until_the_device_ends() -> None:
    source = LiveSource(FakeDevice(n=5, delay=0.01), queue_size=8)
    frames = list(source)
    source.close()
    assert [f.index for f in frames] == [0, 1, 2, 3, 4] and frames[0].intrinsics == CAMERA


def test_a_hung_device_does_not_block_the_consumer() -> None:
    device = FakeDevice(delay=0.01)
    source = LiveSource(device)
    assert wait_until(lambda: device.count >= 3)
    device.hang.set()
    assert device.blocked.wait(1.0)
    source.latest(timeout=0.5)  # whatever was queued before it hung
    # Each call runs on a thread of its own: one that blocked on the hung read would still be
    # alive when the device is (only then) released; the 30 s join is a hang guard, not a limit.
    got: list[object] = []
    asking = threading.Thread(target=lambda: got.append(source.latest(timeout=0.2)), daemon=True)
    asking.start()
    asking.join(30)
    assert not asking.is_alive() and got == [None] and not device.release.is_set()
    closing = threading.Thread(target=source.close, kwargs={"timeout": 1.0}, daemon=True)
    closing.start()  # stopping the device makes its pending read fail; that is expected
    closing.join(30)
    assert not closing.is_alive() and device.stopped
    assert wait_until(lambda: not source.reading, 30)  # the reading thread ended too
    assert source.latest(timeout=0.5) is None  # no error reported for the read stop() broke


def test_device_errors_reach_the_consumer_as_one_sentence() -> None:
    source = LiveSource(FakeDevice(fail_at=2))
    try:
        assert wait_until(lambda: not source.reading)
        assert source.latest(timeout=0.1) is not None  # the frames before the error
        with pytest.raises(SourceError, match="the depth camera failed: USB error"):
            source.latest(timeout=0.1)
    finally:
        source.close()


def fake_realsense(depth_scale: float, raw: np.ndarray) -> SimpleNamespace:
    """A stand-in for the pyrealsense2 module with the calls RealSenseDevice makes."""
    calls: list[tuple] = []

    class DepthFrame:
        def __bool__(self) -> bool:
            return True

        def get_data(self) -> np.ndarray:
            return raw

        def get_timestamp(self) -> float:
            return 1234.5  # milliseconds

    class Frames:
        def __init__(self, empty: bool) -> None:
            self.empty = empty

        def get_depth_frame(self) -> DepthFrame | None:
            return None if self.empty else DepthFrame()

    class Pipeline:
        waits = 0

        def start(self, config: object) -> SimpleNamespace:
            calls.append(("start", config.streams))
            sensor = SimpleNamespace(get_depth_scale=lambda: depth_scale)
            k = SimpleNamespace(fx=600.0, fy=601.0, ppx=319.2, ppy=240.8, width=640, height=480)
            video = SimpleNamespace(get_intrinsics=lambda: k)
            stream = SimpleNamespace(as_video_stream_profile=lambda: video)
            return SimpleNamespace(get_device=lambda: SimpleNamespace(first_depth_sensor=lambda: sensor),
                                   get_stream=lambda kind: stream)

        def wait_for_frames(self, timeout_ms: int) -> Frames:
            Pipeline.waits += 1
            return Frames(empty=Pipeline.waits == 1)  # the first frame set lacks depth

        def stop(self) -> None:
            calls.append(("stop",))

    class Config:
        def __init__(self) -> None:
            self.streams: list[tuple] = []

        def enable_stream(self, *args: object) -> None:
            self.streams.append(args)

        def enable_device(self, serial: str) -> None:
            self.streams.append(("device", serial))

    return SimpleNamespace(pipeline=Pipeline, config=Config, stream=SimpleNamespace(depth="depth"),
                           format=SimpleNamespace(z16="z16"), calls=calls)


def test_realsense_device_reads_millimetres_and_the_stream_intrinsics() -> None:
    raw = np.array([[0, 10000], [12345, 65535]], np.uint16)
    rs = fake_realsense(0.0001, raw)  # 0.1 mm units, as on a D405
    device = RealSenseDevice(640, 480, 30, serial="123", rs=rs)
    k = device.start()
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (600.0, 601.0, 319.2, 240.8, 640, 480)
    assert rs.calls[0] == ("start", [("device", "123"), ("depth", 640, 480, "z16", 30)])
    frame = device.read()
    assert frame.depth_mm.dtype == np.uint16 and frame.depth_mm.tolist() == [[0, 1000], [1234, 6554]]
    assert frame.time == pytest.approx(1.2345)
    device.stop()
    assert rs.calls[-1] == ("stop",)

    millimetres = RealSenseDevice(rs=fake_realsense(0.001, raw))
    millimetres.start()
    assert millimetres.read().depth_mm.tolist() == raw.tolist()


def test_realsense_without_pyrealsense2_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # makes `import pyrealsense2` fail
    with pytest.raises(SourceError, match=r"pip install 'tofmocap\[realsense\]'"):
        realsense_source()


def replay_of(frames: int, fps: float, tmp_path: Path):
    """A recording of `frames` distinct frames (frame i holds i + 1 mm) at `fps`, loaded back."""
    depth = (np.arange(frames, dtype=np.uint16) + 1)[:, None, None] * np.ones((1, 6, 8), np.uint16)
    save_recording(tmp_path / "r.npz", depth, CAMERA, np.arange(frames) / fps + 5.0,
                   {"sensor": "x", "fps": fps, "source": "t"})  # fmt: skip
    return load_recording(tmp_path / "r.npz")


def test_replay_hands_each_frame_over_at_its_time(tmp_path: Path) -> None:
    recording = replay_of(8, 40.0, tmp_path)
    source = replay_source(recording, queue_size=8)
    start = time.monotonic()
    frames = list(source)
    source.close()
    assert [f.index for f in frames] == list(range(8)) and source.dropped == 0
    assert [f.time for f in frames] == pytest.approx(list(recording.timestamps))
    assert [f.depth[0, 0] for f in frames] == pytest.approx([(i + 1) / 1000 for i in range(8)])
    # Never before its time on the wall clock (a loaded machine can only make it later).
    late = [f.received - start - (f.time - 5.0) for f in frames]
    assert min(late) > -0.005 and frames[-1].received - start >= 7 / 40 - 0.005


def test_replay_at_twice_the_speed_takes_half_the_time(tmp_path: Path) -> None:
    source = replay_of(9, 20.0, tmp_path)
    live = LiveSource(ReplayDevice(source, speed=2.0), queue_size=16)
    frames = list(live)
    live.close()
    assert len(frames) == 9
    assert frames[-1].received - frames[0].received >= 8 / 40 - 0.005  # 0.2 s, not 0.4 s
    assert frames[-1].time - frames[0].time == pytest.approx(0.4)  # the recording's own times


def test_a_slow_consumer_gets_the_newest_frames_and_the_rest_are_counted_dropped(tmp_path: Path) -> None:
    source = replay_of(30, 200.0, tmp_path)
    live = replay_source(source, queue_size=2)
    taken = []
    while not live.ended:
        frame = live.latest(timeout=0.5)
        if frame is not None:
            taken.append(frame.index)
            time.sleep(0.04)  # a tracker slower than the camera: about 8 frame periods each
    live.close()
    assert taken[-1] == 29  # the last frame always comes through
    assert taken == sorted(set(taken)) and len(taken) < 15  # in order, most passed over
    assert live.frames_read == 30 and live.dropped == 30 - len(taken)


def test_replay_ends_after_the_last_frame_or_loops_on_with_later_times(tmp_path: Path) -> None:
    recording = replay_of(3, 100.0, tmp_path)
    device = ReplayDevice(recording)
    device.start()
    assert [device.read().time for _ in range(3)] == pytest.approx([5.0, 5.01, 5.02])
    assert device.read() is None and device.read() is None
    looping = ReplayDevice(recording, loop=True)
    looping.start()
    got = [looping.read() for _ in range(7)]
    assert [g.time for g in got] == pytest.approx([5.0, 5.01, 5.02, 5.03, 5.04, 5.05, 5.06])
    assert [int(g.depth_mm[0, 0]) for g in got] == [1, 2, 3, 1, 2, 3, 1]
    with pytest.raises(SourceError, match="replay speed must be a number above 0"):
        ReplayDevice(recording, speed=0.0)


def test_closing_a_replay_ends_a_read_waiting_for_a_late_frame(tmp_path: Path) -> None:
    save_recording(tmp_path / "gap.npz", np.ones((2, 6, 8), np.uint16), CAMERA, [0.0, 100.0],
                   {"sensor": "x", "fps": 1, "source": "t"})  # fmt: skip
    live = replay_source(tmp_path / "gap.npz")
    assert live.latest(timeout=5.0).index == 0
    live.close(timeout=0.1)  # the read waits 100 s for frame 1 unless stop() ends it
    assert wait_until(lambda: not live.reading, 30) and live.frames_read == 1
