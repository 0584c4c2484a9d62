"""Recording files (`.npz`, shared/CONTRACT.md section 1): loading, checking, saving, frames.

Every way a user's file can be wrong raises `RecordingError` with one sentence that names the
file, says what is wrong and what to do, so the command line can print it instead of a traceback.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from tracker.io.npzfile import decode_json, mismatch, read_npz, write_npz_atomic

JOINT_NAMES: tuple[str, ...] = (
    "head", "neck", "chest", "pelvis",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle",
    "right_hip", "right_knee", "right_ankle",
)  # fmt: skip
"""The contract's joint vocabulary, in the order result files use."""

_REQUIRED_KEYS = ("depth", "intrinsics", "timestamps", "meta")
_OPTIONAL_KEYS = ("amplitude", "gt_joints", "gt_joint_names")
_META_KEYS = ("sensor", "fps", "source")


class RecordingError(ValueError):
    """A recording file (or the arrays given to save one) breaks the contract."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera without distortion; pixel centres sit at integer (u, v)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, vfov_deg: float) -> Intrinsics:
        """A centred camera from its field of view, for sensors whose data sheet gives only that."""
        fx = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        fy = (height / 2) / math.tan(math.radians(vfov_deg) / 2)
        return cls(fx, fy, (width - 1) / 2, (height - 1) / 2, width, height)

    def as_array(self) -> np.ndarray:
        """`fx, fy, cx, cy` as float64 (4,), the file's `intrinsics` key."""
        return np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """x/z of each column (W,) and y/z of each row (H,), float32: a pixel's point is z times."""
        ray_x = ((np.arange(self.width) - self.cx) / self.fx).astype(np.float32)
        ray_y = ((np.arange(self.height) - self.cy) / self.fy).astype(np.float32)
        return ray_x, ray_y

    def backproject(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) z-depth in metres -> (H, W, 3) camera-frame points; depth 0 gives the origin."""
        depth_m = np.asarray(depth_m)
        if depth_m.shape != (self.height, self.width):
            raise ValueError(
                f"depth image is {depth_m.shape} but the intrinsics are for "
                f"({self.height}, {self.width}); scale the intrinsics with scaled()."
            )
        ray_x, ray_y = self.pixel_rays()
        return np.stack([depth_m * ray_x, depth_m * ray_y[:, None], depth_m], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 2) pixel (u, v); non-finite where z <= 0."""
        points = np.asarray(points)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(points[..., 2] > 0, points[..., 2], np.nan)
            u = self.fx * points[..., 0] / z + self.cx
            v = self.fy * points[..., 1] / z + self.cy
        return np.stack([u, v], axis=-1)

    def scaled(self, factor: float) -> Intrinsics:
        """The camera of this image resized by `factor` with cv2.resize (one pyramid level).

        The size rounds to whole pixels and the true per-axis ratio is used, so the result
        matches `cv2.resize(image, (width, height))` of the returned width and height exactly.
        """
        width = max(1, round(self.width * factor))
        height = max(1, round(self.height * factor))
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            width, height,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Frame:
    """One depth image ready for the tracker.

    depth: (H, W) float32 z-depth in metres, 0 where the sensor had no return.
    gt_joints: (16, 3) float32 metres in JOINT_NAMES order, NaN where unknown; None when the
    recording has no ground truth.
    received: time.monotonic() when a live source got the frame from its device (what latency is
    measured from); None for frames read from files.
    """

    index: int
    depth: np.ndarray
    intrinsics: Intrinsics
    time: float
    amplitude: np.ndarray | None = None
    gt_joints: np.ndarray | None = None
    received: float | None = None


@dataclass(frozen=True, eq=False)
class Recording:
    """A loaded recording; arrays are read-only and held in memory (made by load_recording).

    depth: (T, H, W) uint16 millimetres; timestamps: (T,) float64 seconds; gt_joints:
    (T, J, 3) float32 metres named by gt_joint_names (file order, not vocabulary order).
    """

    depth: np.ndarray
    intrinsics: Intrinsics
    timestamps: np.ndarray
    meta: dict[str, Any]
    amplitude: np.ndarray | None = None
    gt_joints: np.ndarray | None = None
    gt_joint_names: tuple[str, ...] | None = None
    path: Path | None = None

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    def __iter__(self) -> Iterator[Frame]:
        return (self.frame(i) for i in range(len(self)))

    def frame(self, i: int) -> Frame:
        """Frame i (negative counts from the end) with depth converted to metres."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} is outside this recording's {n} frames")
        i %= n
        gt = self._gt_vocabulary
        return Frame(
            index=i,
            depth=self.depth[i].astype(np.float32) * np.float32(0.001),
            intrinsics=self.intrinsics,
            time=float(self.timestamps[i]),
            amplitude=None if self.amplitude is None else self.amplitude[i],
            gt_joints=None if gt is None else gt[i],
        )

    def first(self, frames: int) -> Recording:
        """The recording's first `frames` frames (all of them if it has fewer)."""
        n = min(frames, len(self))
        return replace(self, depth=self.depth[:n], timestamps=self.timestamps[:n],
                       amplitude=None if self.amplitude is None else self.amplitude[:n],
                       gt_joints=None if self.gt_joints is None else self.gt_joints[:n])  # fmt: skip

    @property
    def fps(self) -> float:
        """The nominal rate from meta; from the timestamps where meta's fps is not a number > 0."""
        fps = self.meta.get("fps")
        if isinstance(fps, int | float) and not isinstance(fps, bool) and 0 < fps < math.inf:
            return float(fps)
        if len(self) < 2:
            return math.nan
        return (len(self) - 1) / self.duration

    @property
    def duration(self) -> float:
        """Seconds from the first frame's timestamp to the last one's."""
        return float(self.timestamps[-1] - self.timestamps[0])

    @cached_property
    def _gt_vocabulary(self) -> np.ndarray | None:
        """gt_in_vocabulary, computed once because frame() hands out its rows (read-only)."""
        if self.gt_joints is None:
            return None
        gt = gt_in_vocabulary(self)
        gt.flags.writeable = False
        return gt


def gt_in_vocabulary(rec: Recording) -> np.ndarray:
    """Ground truth as (T, 16, 3) float32 in JOINT_NAMES order, NaN for joints the file lacks."""
    out = np.full((len(rec), len(JOINT_NAMES), 3), np.nan, dtype=np.float32)
    if rec.gt_joints is not None and rec.gt_joint_names is not None:
        columns = [JOINT_NAMES.index(name) for name in rec.gt_joint_names]
        out[:, columns] = rec.gt_joints
    return out


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Read and check a recording file; every array is loaded once, eagerly, read-only."""
    path = Path(path)
    where = f"Recording '{path}'"
    arrays = read_npz(
        path, where, RecordingError, _REQUIRED_KEYS + _OPTIONAL_KEYS,
        f"save the keys {', '.join(_REQUIRED_KEYS)} together with save_recording or numpy.savez",
    )
    return _checked(arrays, where, path)


def save_recording(
    path: str | os.PathLike[str],
    depth: np.ndarray,
    intrinsics: Intrinsics | Sequence[float] | np.ndarray,
    timestamps: Sequence[float] | np.ndarray,
    meta: Mapping[str, Any],
    amplitude: np.ndarray | None = None,
    gt_joints: np.ndarray | None = None,
    gt_joint_names: Sequence[str] | None = None,
    extras: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Check the arrays as load_recording does, then write `path` exactly (no suffix added).

    The file is written next to its final name and renamed into place, so a crash or a full
    disk leaves either the old file or the complete new one, never a partial file. Float
    inputs are cast to the contract's float dtypes; depth and amplitude must already be uint16
    millimetres (a float there most likely means metres and is refused). `extras` are further
    plain arrays (e.g. a dataset's marker ground truth) stored under their own keys; the
    contract allows such optional keys and load_recording ignores them.
    """
    path = Path(path)
    where = f"Cannot save recording '{path}'"
    if isinstance(intrinsics, Intrinsics):
        intrinsics = intrinsics.as_array()
    if not isinstance(meta, Mapping):
        raise RecordingError(f"{where}: meta must be a dict but is {type(meta).__name__}.")
    try:
        meta_text = json.dumps(dict(meta))
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{where}: meta is not JSON-serialisable ({exc}); fix it.") from exc
    arrays: dict[str, Any] = {
        "depth": np.asarray(depth),
        "intrinsics": _as_float(intrinsics, np.float64, "intrinsics", where),
        "timestamps": _as_float(timestamps, np.float64, "timestamps", where),
        "meta": np.array(meta_text),
    }
    if amplitude is not None:
        arrays["amplitude"] = np.asarray(amplitude)
    if gt_joints is not None:
        arrays["gt_joints"] = _as_float(gt_joints, np.float32, "gt_joints", where)
    if gt_joint_names is not None:
        arrays["gt_joint_names"] = np.asarray([str(n) for n in gt_joint_names], dtype=np.str_)
    _checked(arrays, where, path)
    for key, value in (extras or {}).items():
        value = np.asarray(value)
        if not key.isidentifier() or key in arrays or key in _REQUIRED_KEYS + _OPTIONAL_KEYS:
            raise RecordingError(f"{where}: extra key {key!r} clashes with the contract; rename it.")
        if value.dtype.kind not in "biufU":
            raise RecordingError(
                f"{where}: extra '{key}' is {value.dtype}; store numeric, bool or string arrays."
            )
        arrays[key] = value

    # bzip2 members: a third smaller than deflate on noisy depth; numpy.load reads them.
    write_npz_atomic(path, arrays, where, RecordingError, zipfile.ZIP_BZIP2)


def _as_float(value: Any, dtype: type[np.floating], key: str, where: str) -> np.ndarray:
    """Cast float-like input to the contract dtype; anything else is left for the checks."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"{where}: '{key}' is not an array ({exc}); pass numbers.") from exc
    if array.dtype.kind in "fiu":
        return array.astype(dtype, copy=False)
    raise RecordingError(f"{where}: '{key}' must be numeric but is {array.dtype}; pass numbers.")


def _refuse_wrapping_cast(value: Any, key: str, fail: Any) -> None:
    """Integers of another dtype outside 0..65535 get their own message: the usual advice,
    `.astype(np.uint16)`, would wrap them around into wrong but plausible depths."""
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "iu" or value.size == 0:
        return
    if value.dtype.itemsize == 2 and value.dtype.kind == "u":
        return
    lo, hi = int(value.min()), int(value.max())
    if lo < 0 or hi > 65535:
        raise fail(
            f"'{key}' is {value.dtype} with values from {lo} to {hi}, outside uint16's 0 to 65535",
            "clip it to that range (0 = no return) before storing it as uint16; a bare "
            ".astype(np.uint16) would wrap the values around",
        )


def _checked(arrays: Mapping[str, Any], where: str, path: Path | None) -> Recording:
    """Check `arrays` against the contract table and build the Recording they describe."""

    def fail(problem: str, fix: str) -> RecordingError:
        return RecordingError(f"{where}: {problem}; {fix}.")

    def expect(key: str, dtype: type[np.generic], ndim: int, shape_text: str, fix: str) -> Any:
        """The array under `key` if its dtype (any byte order) and rank are right."""
        value = arrays[key]
        if dtype is np.uint16:
            _refuse_wrapping_cast(value, key, fail)
        problem = mismatch(value, dtype, ndim, shape_text)
        if problem:
            raise fail(f"'{key}' {problem}", fix)
        if value.dtype.byteorder not in "=|":  # hand out native arrays: OpenCV refuses others
            value = value.astype(value.dtype.newbyteorder("="))
            value.flags.writeable = False
        return value

    missing = [key for key in _REQUIRED_KEYS if key not in arrays]
    if missing:
        raise fail(
            f"the required key(s) {', '.join(missing)} are missing",
            f"a recording holds {', '.join(_REQUIRED_KEYS)} (see the recording format)",
        )

    depth = expect(
        "depth", np.uint16, 3, "(T, H, W)",
        "store millimetres as np.round(depth_m * 1000).astype(np.uint16)",
    )  # fmt: skip
    n_frames, height, width = depth.shape
    if n_frames == 0:
        raise fail("'depth' holds 0 frames", "a recording needs at least one frame")
    if height == 0 or width == 0:
        raise fail(f"'depth' frames are {height}x{width} pixels", "store non-empty images")

    k = expect("intrinsics", np.float64, 1, "(4,)", "store fx, fy, cx, cy in pixels")
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise fail(
            f"'intrinsics' must be 4 finite numbers fx, fy, cx, cy with fx, fy > 0 but are {k}",
            "store the camera's calibration in pixels",
        )

    t = expect("timestamps", np.float64, 1, "(T,)", "store seconds as float64")
    if t.shape != (n_frames,):
        raise fail(f"'timestamps' has {t.shape[0]} entries for {n_frames} frames", "store one each")
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise fail(f"'timestamps' is not finite at frame {bad} ({t[bad]})", "store real seconds")
    steps = np.diff(t)
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise fail(
            f"'timestamps' must be strictly increasing but frame {bad} (t={float(t[bad])!r} s) does "
            f"not come after frame {bad - 1} (t={float(t[bad - 1])!r} s)",
            "fix or re-derive the timestamps",
        )

    meta_array = expect("meta", np.str_, 0, "0-d string", "store np.array(json.dumps(meta))")
    try:
        meta = decode_json(str(meta_array[()]))
    except ValueError as exc:
        raise fail(f"'meta' is not valid JSON ({exc})", "store json.dumps of a dict") from None
    if not isinstance(meta, dict):
        raise fail(f"'meta' is JSON {type(meta).__name__}, not an object", "store a JSON object")
    lacking = [key for key in _META_KEYS if key not in meta]
    if lacking:
        raise fail(f"'meta' lacks {', '.join(lacking)}", "add sensor, fps and source to it")

    amplitude = None
    if "amplitude" in arrays:
        amplitude = expect("amplitude", np.uint16, 3, "(T, H, W)", "store it as uint16")
        if amplitude.shape != depth.shape:
            raise fail(
                f"'amplitude' is {amplitude.shape} but 'depth' is {depth.shape}",
                "store one amplitude image per depth image",
            )

    gt = names = None
    if ("gt_joints" in arrays) != ("gt_joint_names" in arrays):
        raise fail(
            "'gt_joints' and 'gt_joint_names' must come together but only one is present",
            "store both or neither",
        )
    if "gt_joints" in arrays:
        gt = expect("gt_joints", np.float32, 3, "(T, J, 3)", "store metres as float32")
        name_array = expect("gt_joint_names", np.str_, 1, "(J,)", "store the joint names")
        names = tuple(str(n) for n in name_array)
        if gt.shape[0] != n_frames or gt.shape[2] != 3:
            raise fail(
                f"'gt_joints' is {gt.shape} for {n_frames} frames", "store (T, J, 3) positions"
            )
        if gt.shape[1] != len(names):
            raise fail(
                f"'gt_joints' has {gt.shape[1]} joints but 'gt_joint_names' has {len(names)} names",
                "store one name per joint column",
            )
        unknown = sorted(set(names) - set(JOINT_NAMES))
        if unknown:
            raise fail(
                f"'gt_joint_names' holds unknown joint name(s) {', '.join(unknown)}",
                f"use names from the joint vocabulary ({', '.join(JOINT_NAMES)})",
            )
        if len(set(names)) != len(names):
            raise fail("'gt_joint_names' names a joint twice", "store each joint once")
        if np.any(np.isinf(gt)):
            raise fail("'gt_joints' holds infinite values", "store NaN where a joint is unknown")

    return Recording(
        depth=depth,
        intrinsics=Intrinsics(float(k[0]), float(k[1]), float(k[2]), float(k[3]), width, height),
        timestamps=t,
        meta=meta,
        amplitude=amplitude,
        gt_joints=gt,
        gt_joint_names=names,
        path=path,
    )
