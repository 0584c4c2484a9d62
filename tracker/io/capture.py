"""Recording a live source into a contract recording (shared/CONTRACT.md section 1).

A `FrameCapture` is set as a LiveSource's `tap`, so it keeps every frame the camera delivers,
also those the tracker was too slow to take, as the camera gave them (uint16 millimetres). It
holds them in memory up to a size limit (a camera at 640x480 and 30 frames/s gives 18 MB/s) and
`save` writes them with save_recording, which writes atomically.
"""

from __future__ import annotations

import threading
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from tracker.io.recording import Intrinsics, save_recording
from tracker.io.sources import DeviceFrame

DEFAULT_LIMIT_BYTES = 1 << 30


class FrameCapture:
    """Device frames kept in arrival order, to be saved as one recording.

    Thread-safe: `add` runs on the source's reading thread, the rest anywhere. Frames whose time
    does not come after the last kept one are left out (the format wants strictly increasing
    timestamps) and counted in `skipped`; once `limit_bytes` is reached, `full` is set and later
    frames are left out too.
    """

    def __init__(self, intrinsics: Intrinsics, meta: dict[str, Any],
                 limit_bytes: int = DEFAULT_LIMIT_BYTES) -> None:  # fmt: skip
        self.intrinsics, self.meta, self.limit_bytes = intrinsics, dict(meta), limit_bytes
        self._lock = threading.Lock()
        self._depth: list[np.ndarray] = []
        self._amplitude: list[np.ndarray | None] = []
        self._times: list[float] = []
        self._bytes = 0
        self.skipped = 0
        self.full = False

    def add(self, frame: DeviceFrame) -> None:
        """Keep one frame (a copy: a device may reuse its buffers)."""
        size = frame.depth_mm.nbytes + (0 if frame.amplitude is None else frame.amplitude.nbytes)
        with self._lock:
            if self._times and frame.time <= self._times[-1]:
                self.skipped += 1
                return
            if self._bytes + size > self.limit_bytes:
                self.full = True
                self.skipped += 1
                return
            self._depth.append(np.array(frame.depth_mm, np.uint16))
            self._amplitude.append(None if frame.amplitude is None else np.array(frame.amplitude, np.uint16))
            self._times.append(float(frame.time))
            self._bytes += size

    def __len__(self) -> int:
        with self._lock:
            return len(self._times)

    def save(self, path: str | Path) -> Path:
        """Write the frames kept so far as a recording at `path` (RecordingError when none are)."""
        with self._lock:
            depth, times, amplitude = list(self._depth), list(self._times), list(self._amplitude)
        stack = np.stack(depth) if depth else np.zeros((0, self.intrinsics.height, self.intrinsics.width),
                                                       np.uint16)  # fmt: skip
        with_amplitude = bool(amplitude) and all(a is not None for a in amplitude)
        meta = {**self.meta, "frames_skipped": self.skipped}
        save_recording(path, stack, self.intrinsics, np.array(times, np.float64), meta,
                       amplitude=np.stack(amplitude) if with_amplitude else None)  # fmt: skip
        return Path(path)


def timestamped_path(folder: str | Path, prefix: str = "live", now: datetime | None = None) -> Path:
    """`folder/prefix-YYYYmmdd-HHMMSS.npz`, with -2, -3, ... added where that name is taken."""
    folder = Path(folder)
    stem = f"{prefix}-{(now or datetime.now()).strftime('%Y%m%d-%H%M%S')}"
    path, n = folder / f"{stem}.npz", 1
    while path.exists():
        n += 1
        path = folder / f"{stem}-{n}.npz"
    return path
