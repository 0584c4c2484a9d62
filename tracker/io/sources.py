"""Frame sources: recordings, PNG folders and live cameras, all yielding `Frame`s.

A consumer (the tracker loop, the web app) iterates a source or, for a live camera, asks for
`latest()`. A live camera is read on its own thread into a small queue that drops the oldest
frame when full, so a slow consumer sees the newest frames and a slow or hung device never
blocks the consumer longer than the timeout it passes.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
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
    device raises on its thread come back as SourceError from the next call.
    """

    def __init__(self, device: DepthDevice, queue_size: int = 2) -> None:
        self.device = device
        self.intrinsics = device.start()
        self._queue: queue.Queue[Frame | None] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._ended = False
        self.dropped = 0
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
                frame = Frame(
                    index=index,
                    depth=np.asarray(got.depth_mm, dtype=np.float32) * np.float32(0.001),
                    intrinsics=self.intrinsics,
                    time=float(got.time),
                    amplitude=got.amplitude,
                )
                index += 1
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
        while not self._ended and not self._stop.is_set():
            frame = self.latest(timeout=0.5)
            if frame is not None:
                yield frame

    def close(self, timeout: float = 1.0) -> None:
        """Stop reading and the device; waits at most `timeout` s for a hung device's thread."""
        self._stop.set()
        self._thread.join(timeout)
        self.device.stop()
