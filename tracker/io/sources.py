"""Frame sources: recordings, PNG folders and live cameras, all yielding `Frame`s.

A consumer (the tracker loop, the web app) iterates a source or, for a live camera, asks for
`latest()`. A live camera is read on its own thread into a small queue that drops the oldest
frame when full, so a slow consumer sees the newest frames and a slow or hung device never
blocks the consumer longer than the timeout it passes. `ReplayDevice` plays a recording as such a
camera (at its own rate on the wall clock), so the live path can be run and tested without one.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from tracker.io.formats.png import intrinsics_of, iter_depth, scan_png_folder
from tracker.io.recording import Frame, Intrinsics, Recording, load_recording


class SourceError(ValueError):
    """A frame source that cannot deliver frames; the message is one sentence."""


class FrameSource(Protocol):
    """Anything that yields frames in order and can be closed."""

    def __iter__(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


class RecordingSource:
    """The frames of a recording file (or a loaded Recording), in order."""

    def __init__(self, recording: Recording | str | Path) -> None:
        self.recording = recording if isinstance(recording, Recording) else load_recording(recording)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.recording)

    def close(self) -> None:
        """Nothing to release: the recording is in memory."""


class PngFolderSource:
    """The frames of a folder of 16-bit depth PNGs (see tracker/io/formats/png.py), read lazily."""

    def __init__(self, folder: str | Path, intrinsics: str | None = None,
                 depth_scale_mm: float | None = None, fps: float | None = None) -> None:
        self.sequence = scan_png_folder(folder, intrinsics, depth_scale_mm, fps)

    def __iter__(self) -> Iterator[Frame]:
        for i, depth in enumerate(iter_depth(self.sequence)):
            camera = intrinsics_of(self.sequence, depth.shape[1], depth.shape[0])
            metres = depth.astype(np.float32) * np.float32(0.001)
            yield Frame(index=i, depth=metres, intrinsics=camera, time=float(self.sequence.times[i]))

    def close(self) -> None:
        """Nothing to release: each PNG is opened and closed as it is read."""


@dataclass(frozen=True)
class DeviceFrame:
    """What a depth device hands over per frame: uint16 z-depth in mm, seconds, optional IR."""

    depth_mm: np.ndarray
    time: float
    amplitude: np.ndarray | None = None


class DepthDevice(Protocol):
    """A live depth camera, such as tracker.io.realsense.RealSenseDevice."""

    def start(self) -> Intrinsics:
        """Open the camera; returns its depth camera's intrinsics."""
        ...

    def read(self) -> DeviceFrame | None:
        """The next frame, waiting for it; None when the device has no more (unplugged, ended)."""
        ...

    def stop(self) -> None: ...


class LiveSource:
    """A depth device read on a background thread into a bounded queue that drops old frames.

    `latest(timeout)` gives the newest frame not yet handed out, waiting at most `timeout`
    seconds; iterating yields frames until the device ends or the source is closed. Errors the
    device raises on its thread come back as SourceError from the next call (or at the end of an
    iteration). `frames_read` counts
    the frames the device delivered and `dropped` those of them never handed out (pushed out of
    the full queue, or passed over by `latest` for a newer one). `tap`, when set, sees every
    frame as the device delivers it, on the reading thread (a recorder keeps them all).
    """

    def __init__(self, device: DepthDevice, queue_size: int = 2) -> None:
        self.device = device
        self.intrinsics = device.start()
        self._queue: queue.Queue[Frame | None] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._ended = False
        self.dropped = 0
        self.frames_read = 0
        self.tap: Callable[[DeviceFrame], None] | None = None
        self._thread = threading.Thread(target=self._run, name="depth-device", daemon=True)
        self._thread.start()

    def _put(self, item: Frame | None) -> None:
        """Queue `item`, dropping the oldest queued frame when full (never blocks)."""
        while True:
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def _run(self) -> None:
        index = 0
        try:
            while not self._stop.is_set():
                got = self.device.read()
                if got is None:
                    break
                received = time.monotonic()
                tap = self.tap
                if tap is not None:
                    tap(got)
                frame = Frame(
                    index=index,
                    depth=np.asarray(got.depth_mm, dtype=np.float32) * np.float32(0.001),
                    intrinsics=self.intrinsics,
                    time=float(got.time),
                    amplitude=got.amplitude,
                    received=received,
                )
                index += 1
                self.frames_read = index
                if not self._stop.is_set():
                    self._put(frame)
        except Exception as exc:  # the device's own errors, reported to the consumer
            if not self._stop.is_set():  # stopping a device may make a pending read fail
                self._error = exc
        self._put(None)  # end marker

    def latest(self, timeout: float = 0.1) -> Frame | None:
        """The newest frame not handed out yet, waiting up to `timeout` s; None if none came."""
        newest: Frame | None = None
        try:
            item = self._queue.get(timeout=timeout) if not self._ended else self._queue.get_nowait()
            while True:
                if item is None:
                    self._ended = True
                    break
                if newest is not None:
                    self.dropped += 1
                newest = item
                item = self._queue.get_nowait()
        except queue.Empty:
            pass
        if self._error is not None and newest is None:
            raise SourceError(f"the depth camera failed: {self._error}") from self._error
        return newest

    @property
    def reading(self) -> bool:
        """True while the background thread is still reading the device."""
        return self._thread.is_alive()

    @property
    def ended(self) -> bool:
        """True once the device has stopped delivering and every frame was handed out."""
        return self._ended

    def __iter__(self) -> Iterator[Frame]:
        """The queued frames in order (the queue's own dropping is all that skips any)."""
        while not self._ended and not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            if item is None:
                self._ended = True
                if self._error is not None:
                    raise SourceError(f"the depth camera failed: {self._error}") from self._error
                return
            yield item

    def close(self, timeout: float = 1.0) -> None:
        """Stop reading and the device; waits at most `timeout` s for a hung device's thread."""
        self._stop.set()
        self._thread.join(timeout)
        self.device.stop()


class ReplayDevice:
    """A recording played as a depth camera: frame i is handed over when its timestamp comes round
    on the wall clock (divided by `speed`), however slow the consumer, so a LiveSource around it
    drops frames as it would for a real camera. With `loop` it starts over after the last frame,
    its times going on one frame period later, as a camera's do; without, it ends there."""

    def __init__(self, recording: Recording, speed: float = 1.0, loop: bool = False) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise SourceError(f"the replay speed must be a number above 0, not {speed}.")
        self.recording, self.speed, self.loop = recording, speed, loop
        n = len(recording)
        period = recording.duration / (n - 1) if n > 1 else 1.0 / recording.fps
        self._cycle = recording.duration + (period if math.isfinite(period) else 1.0)
        self._stopped = threading.Event()
        self._next = 0
        self._start = 0.0

    def start(self) -> Intrinsics:
        """Start the clock at the first frame; returns the recording's intrinsics."""
        self._stopped.clear()
        self._next, self._start = 0, time.monotonic()
        return self.recording.intrinsics

    def read(self) -> DeviceFrame | None:
        """The next frame, at its time; None after the last (without loop) or once stopped."""
        rec = self.recording
        cycle, i = divmod(self._next, len(rec))
        if cycle and not self.loop:
            return None
        t = float(rec.timestamps[i]) + cycle * self._cycle
        due = self._start + (t - float(rec.timestamps[0])) / self.speed
        if self._stopped.wait(max(0.0, due - time.monotonic())):
            return None
        self._next += 1
        return DeviceFrame(rec.depth[i], t, None if rec.amplitude is None else rec.amplitude[i])

    def stop(self) -> None:
        """End a read waiting for its frame's time."""
        self._stopped.set()


def replay_source(recording: Recording | str | Path, speed: float = 1.0, loop: bool = False,
                  queue_size: int = 2) -> LiveSource:
    """A LiveSource playing a recording (or a recording file) as a camera, see ReplayDevice."""
    if not isinstance(recording, Recording):
        recording = load_recording(recording)
    return LiveSource(ReplayDevice(recording, speed, loop), queue_size=queue_size)
