"""Intel RealSense depth cameras (D400/L500 series) as a live frame source, via `pyrealsense2`.

`pyrealsense2` is an optional extra (`pip install 'tofmocap[realsense]'`), imported only when a
device is opened. The depth stream is z16: z-depth (along the optical axis, as the contract
wants) in units of the sensor's depth scale, converted here to millimetres. Its intrinsics are
the stream's own (the D400 depth stream is rectified, without distortion).
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from tracker.io.recording import Intrinsics
from tracker.io.sources import DeviceFrame, LiveSource, SourceError


def _import_realsense() -> ModuleType:
    try:
        import pyrealsense2
    except ImportError:
        raise SourceError(
            "pyrealsense2 is not installed; install it with pip install 'tofmocap[realsense]' "
            "to use a RealSense camera."
        ) from None
    return pyrealsense2


class RealSenseDevice:
    """One RealSense camera's depth stream; `rs` is the pyrealsense2 module (or a stand-in)."""

    def __init__(self, width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None,
                 timeout_ms: int = 1000, rs: ModuleType | None = None) -> None:
        self.width, self.height, self.fps, self.serial = width, height, fps, serial
        self.timeout_ms = timeout_ms
        self.rs = rs if rs is not None else _import_realsense()
        self._pipeline = None
        self._mm_per_unit = 1.0

    def start(self) -> Intrinsics:
        """Start streaming depth; returns the depth stream's intrinsics."""
        rs = self.rs
        config = rs.config()
        if self.serial is not None:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            raise SourceError(f"cannot start the RealSense camera ({exc}); check that it is plugged in "
                              "and supports this resolution and rate.") from None
        self._pipeline = pipeline
        self._mm_per_unit = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        k = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        return Intrinsics(float(k.fx), float(k.fy), float(k.ppx), float(k.ppy), int(k.width), int(k.height))

    def read(self) -> DeviceFrame:
        """The next depth frame in millimetres (waits up to the timeout; raises if none comes)."""
        depth = None
        while not depth:  # a frame set may lack its depth frame; wait for the next one
            depth = self._pipeline.wait_for_frames(self.timeout_ms).get_depth_frame()
        raw = np.asanyarray(depth.get_data())
        if self._mm_per_unit == 1.0:
            mm = raw.astype(np.uint16, copy=True)
        else:
            mm = np.clip(np.rint(raw * self._mm_per_unit), 0, 65535).astype(np.uint16)
        return DeviceFrame(depth_mm=mm, time=depth.get_timestamp() / 1000.0)

    def stop(self) -> None:
        """Stop streaming (a read waiting on the camera then fails, which LiveSource expects)."""
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None


def realsense_source(width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None,
                     queue_size: int = 2) -> LiveSource:
    """A LiveSource reading the first (or the `serial`) RealSense camera."""
    return LiveSource(RealSenseDevice(width, height, fps, serial), queue_size=queue_size)
