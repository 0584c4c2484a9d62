"""The Stanford time-of-flight motion-capture datasets as recordings.

Neither dataset ships with this project; download them from their authors. Both files are
little-endian sequences of fixed-size frame records with no file header.

**ToF (`*.cal.bin`)**, from Ganapathi, Plagemann, Koller and Thrun, *Real Time Motion Capture
Using a Single Time-of-Flight Camera* (CVPR 2010): 28 sequences from a MESA SwissRanger SR4000
at 25 frames/s with active-marker ground truth. One record (a C struct):

    offset  field
    0       int32   magic, always -1982
    4       int32   frame number
    8       int64   timestamp
    16      float32 xyz[176*144][3]           points in the camera frame
    304144  uint16  dist[176*144]             radial distance (not used)
    354832  uint16  amp[176*144]              amplitude -> the recording's `amplitude`
    405520  uint16  conf[176*144]             confidence (not used)
    456208  int32   marker count              slots in use below
    456212  64 x {int32 id, int32 frame, float32 x, y, z, float32 cond, uint32 flag}
    458004  (end; compilers that align the int64 pad the record to 458,008 bytes)

The record size (458,004 or 458,008) is read from the file: where the second magic number is.
Markers are stored by id as `gt_markers` (T, M, 3) float32, metres, the recording's camera
frame, NaN where the marker was not seen (cond < 0) or not listed, with `gt_marker_ids` (M,)
int32, the ids seen in use in any frame, ascending. They are marker positions, not the
contract's 16 joints, so no `gt_joints` is written; `python -m tracker evaluate --markers`
scores a result against them.

**EVAL (`seq_*.bin`)**, from Ganapathi, Plagemann, Koller and Thrun, *Real-Time Human Pose
Tracking from Range Data* (ECCV 2012): 320x240 points per frame with 32 named markers and 32
joint positions; frames are 930,704 bytes. The points take 320*240*3*4 = 921,600 bytes and
the markers and joints 2*32*3*4 = 768, which leaves 8,336 = 16 + 32*256 + 32*4 bytes. This
reader assumes the layout below, worked out from those sizes rather than from a
specification (a header like the ToF one, 256-byte names, a per-marker flag):

    0       int32   frame number
    4       int32   marker count (32)
    8       int64   timestamp
    16      float32 xyz[320*240][3]
    921616  float32 markers[32][3]
    922000  float32 joints[32][3]
    922384  char    marker names[32][256]     NUL-padded ASCII
    930576  int32   marker seen[32]           non-zero where seen
    930704  (end)

The markers become `gt_markers` (NaN where unseen), `gt_marker_ids` (0..31) and
`gt_marker_names`, the joints `gt_eval_joints` (T, 32, 3) (their names are not in the
file, so they are not mapped onto the contract's vocabulary). A file whose size is not a
whole number of frames, or whose points do not form a camera image at these offsets, is
refused with one sentence.

**Geometry, both formats.** Neither file says which of its two image sizes is the row
count, nor its camera: the reader tries both readings of the point array and keeps the one
where x/z and y/z are linear in column and row (a pinhole camera); a least-squares fit of
column against x/z and row against y/z then gives fx, cx and fy, cy. Where x or y grows
against the column or row, that axis is flipped (points and markers alike) so the result is
the contract's x right, y down, z forward. Depth is the points' z in millimetres. Units are
told from the magnitudes: a median z above 50 means millimetres (a person is 0.5-10 m
away), otherwise metres; the same rule is applied to the markers on their own. Timestamps
are in a unit the files do not state: the one (ns, 100 ns, us, ms or s) that makes the
median frame interval closest to the nominal rate is taken; `--fps` replaces them with
frame numbers over that rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.io.formats import FormatError
from tracker.io.recording import RecordingError, save_recording

TOF_MAGIC = -1982
TOF_DIMS = (176, 144)
TOF_RECORD = 458_004
TOF_MARKERS = 64
EVAL_DIMS = (320, 240)
EVAL_RECORD = 930_704
EVAL_MARKERS = 32
EVAL_NAME_BYTES = 256

MAX_FIT_RMS_PX = 3.0
"""A reading whose pinhole fit is off by more than this is not a camera image."""

_TICKS = {"ns": 1e-9, "100ns": 1e-7, "us": 1e-6, "ms": 1e-3, "s": 1.0}


def _marker_dtype() -> np.dtype:
    return np.dtype([("id", "<i4"), ("frame", "<i4"), ("pos", "<f4", (3,)), ("cond", "<f4"),
                     ("flag", "<u4")])


def tof_dtype(record_size: int = TOF_RECORD) -> np.dtype:
    """One `*.cal.bin` frame record; `record_size` 458,008 includes the tail padding."""
    n = TOF_DIMS[0] * TOF_DIMS[1]
    fields = [("magic", "<i4"), ("frame", "<i4"), ("timestamp", "<i8"), ("xyz", "<f4", (n, 3)),
              ("dist", "<u2", (n,)), ("amp", "<u2", (n,)), ("conf", "<u2", (n,)),
              ("n_markers", "<i4"), ("markers", _marker_dtype(), (TOF_MARKERS,))]
    packed = np.dtype(fields)
    return np.dtype({"names": packed.names, "formats": [packed.fields[k][0] for k in packed.names],
                     "offsets": [packed.fields[k][1] for k in packed.names], "itemsize": record_size})


def eval_dtype() -> np.dtype:
    """One EVAL `seq_*.bin` frame record, in the layout this module's docstring assumes."""
    n = EVAL_DIMS[0] * EVAL_DIMS[1]
    return np.dtype([("frame", "<i4"), ("n_markers", "<i4"), ("timestamp", "<i8"),
                     ("xyz", "<f4", (n, 3)), ("markers", "<f4", (EVAL_MARKERS, 3)),
                     ("joints", "<f4", (EVAL_MARKERS, 3)),
                     ("names", f"S{EVAL_NAME_BYTES}", (EVAL_MARKERS,)),
                     ("seen", "<i4", (EVAL_MARKERS,))])


@dataclass(frozen=True)
class CameraFit:
    """How a flat point array becomes an image, and the pinhole camera that fits it.

    rows, cols: the reading of the flat array; transpose: whether x runs down those rows (so
    the image is its transpose); flip_x, flip_y: axes turned round to make fx, fy positive;
    rms_px: the fit's root-mean-square residual in pixels.
    """

    rows: int
    cols: int
    transpose: bool
    fx: float
    fy: float
    cx: float
    cy: float
    flip_x: bool
    flip_y: bool
    rms_px: float

    def image(self, flat: np.ndarray) -> np.ndarray:
        """(..., rows*cols, C) per-point values -> (..., H, W, C) in the fitted orientation."""
        grid = flat.reshape(flat.shape[:-2] + (self.rows, self.cols, flat.shape[-1]))
        return np.swapaxes(grid, -3, -2) if self.transpose else grid

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Points in the file's axes -> the contract's (x right, y down, z forward)."""
        sign = np.array([-1.0 if self.flip_x else 1.0, -1.0 if self.flip_y else 1.0, 1.0])
        return points * sign.astype(points.dtype)


def _plane_fit(r: np.ndarray, c: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares value = a r + b c + d: coefficients (a, b, d) and residuals."""
    design = np.stack([r, c, np.ones_like(r)], axis=1)
    coef, *_ = np.linalg.lstsq(design, value, rcond=None)
    return coef, value - design @ coef


def fit_camera(xyz: np.ndarray, dims: tuple[int, int], where: str) -> CameraFit:
    """Decide the reading of (F, N, 3) points (N = dims[0]*dims[1]) and fit the pinhole camera."""
    best: CameraFit | None = None
    best_rms = math.inf
    for rows, cols in (dims, dims[::-1]):
        grid = xyz.reshape(xyz.shape[0], rows, cols, 3).astype(np.float64)
        z = grid[..., 2]
        ok = np.isfinite(grid).all(axis=-1) & (z > 0)
        if ok.sum() < 10:
            raise FormatError(f"{where} has fewer than 10 valid points in its first frames; "
                              "it holds no depth image.")
        _, r, c = np.nonzero(ok)
        r, c = r.astype(np.float64), c.astype(np.float64)
        ray_x, ray_y = grid[..., 0][ok] / z[ok], grid[..., 1][ok] / z[ok]
        ax, res_x = _plane_fit(r, c, ray_x)
        ay, res_y = _plane_fit(r, c, ray_y)
        x_on_cols = abs(ax[1]) >= abs(ax[0])
        y_on_rows = abs(ay[0]) >= abs(ay[1])
        step_x, step_y = max(abs(ax[0]), abs(ax[1])), max(abs(ay[0]), abs(ay[1]))
        if x_on_cols != y_on_rows or step_x == 0 or step_y == 0:
            continue  # x and y change along the same image axis: not a camera image
        rms = float(np.sqrt(np.mean((res_x / step_x) ** 2 + (res_y / step_y) ** 2)))
        if rms >= best_rms:
            continue
        u, v = (c, r) if x_on_cols else (r, c)
        fx, cx = np.polyfit(ray_x, u, 1)
        fy, cy = np.polyfit(ray_y, v, 1)
        best_rms = rms
        best = CameraFit(rows, cols, not x_on_cols, abs(float(fx)), abs(float(fy)), float(cx),
                         float(cy), bool(fx < 0), bool(fy < 0), rms)
    if best is None or best.rms_px > MAX_FIT_RMS_PX:
        off = "" if best is None else f" (the best is off by {best.rms_px:.1f} pixels)"
        raise FormatError(
            f"{where}: its points fit no pinhole camera in either row order{off}, so the file is "
            "not in the expected layout or is damaged."
        )
    return best


def _to_millimetres(values: np.ndarray) -> float:
    """1000 if finite positive `values` look like metres, 1 if millimetres (see the docstring)."""
    finite = values[np.isfinite(values) & (values > 0)]
    if finite.size == 0:
        return 1000.0
    return 1.0 if float(np.median(finite)) > 50.0 else 1000.0


def _times(frames: np.ndarray, ticks: np.ndarray, nominal_fps: float,
           fps: float | None) -> tuple[np.ndarray, float, str]:
    """Seconds from 0 per frame, the frame rate and where the times came from."""
    if fps is not None:
        if not fps > 0:
            raise FormatError(f"--fps must be positive, not {fps}.")
        return (frames - frames[0]).astype(np.float64) / fps, float(fps), "frame numbers"
    steps = np.diff(ticks)
    if len(ticks) > 1 and np.all(steps > 0):
        median = float(np.median(steps))
        unit = min(_TICKS, key=lambda k: abs(math.log(median * _TICKS[k] * nominal_fps)))
        seconds = (ticks - ticks[0]).astype(np.float64) * _TICKS[unit]
        return seconds, 1.0 / (median * _TICKS[unit]), f"timestamps in {unit}"
    if len(frames) > 1 and np.any(np.diff(frames) <= 0):
        frames = np.arange(len(frames))
    return (frames - frames[0]).astype(np.float64) / nominal_fps, nominal_fps, "frame numbers"


def _depth_mm(z: np.ndarray, scale: float) -> np.ndarray:
    """z in the file's unit -> uint16 millimetres, 0 where invalid or out of range."""
    mm = np.rint(z * scale)
    ok = np.isfinite(mm) & (mm > 0) & (mm <= 65535)
    return np.where(ok, mm, 0).astype(np.uint16)


def _records(path: Path, sizes: tuple[int, ...], check_magic: bool, what: str) -> tuple[int, int]:
    """(record size, frame count) of a file of fixed-size records, or one sentence why not."""
    try:
        total = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(4)
            magics = {}
            for size in sizes if check_magic else ():
                fh.seek(size)
                magics[size] = fh.read(4)
    except OSError as exc:
        raise FormatError(f"cannot read {path} ({exc.strerror}).") from None
    if total == 0:
        raise FormatError(f"{path} is empty; it holds no {what} frames.")
    magic = np.int32(TOF_MAGIC).tobytes()
    if check_magic and head != magic:
        raise FormatError(f"{path} does not start with the magic number {TOF_MAGIC}, so it is not "
                          f"a {what} file.")
    size = sizes[0]
    if check_magic:
        following = [s for s in sizes if magics[s] == magic]
        single = [s for s in sizes if total == s]
        if following:
            size = following[0]
        elif single:
            size = single[0]
        elif total < min(sizes):
            raise FormatError(f"{path} is {total:,} bytes, shorter than one {what} frame "
                              f"({min(sizes):,}); the file is truncated.")
        else:
            raise FormatError(f"{path} has no second frame after {' or '.join(f'{s:,}' for s in sizes)} "
                              "bytes; the file is damaged or truncated.")
    count, rest = divmod(total, size)
    if rest:
        raise FormatError(f"{path} ends {rest:,} bytes into frame {count + 1} (frames are {size:,} "
                          "bytes); the file is truncated.")
    return size, count


def _save(out: str | Path, depth: np.ndarray, fit: CameraFit, times: np.ndarray, meta: dict,
          amplitude: np.ndarray | None, extras: dict[str, np.ndarray]) -> None:
    try:
        save_recording(out, depth, (fit.fx, fit.fy, fit.cx, fit.cy), times, meta,
                       amplitude=amplitude, extras=extras)
    except RecordingError as exc:
        raise FormatError(str(exc)) from None


def _fit_meta(fit: CameraFit, unit: float, marker_unit: float) -> dict:
    return {
        "points_unit": "m" if unit == 1000.0 else "mm",
        "markers_unit": "m" if marker_unit == 1000.0 else "mm",
        "stored_rows": fit.rows, "stored_cols": fit.cols, "transposed": fit.transpose,
        "flipped_x": fit.flip_x, "flipped_y": fit.flip_y, "pinhole_rms_px": fit.rms_px,
    }  # fmt: skip


def read_tof(path: str | Path) -> np.ndarray:
    """The records of a `*.cal.bin` file (memory-mapped), after checking size and magic numbers."""
    path = Path(path)
    size, count = _records(path, (TOF_RECORD + 4, TOF_RECORD), True, "Stanford ToF (.cal.bin)")
    records = np.memmap(path, dtype=tof_dtype(size), mode="r", shape=(count,))
    bad = np.flatnonzero(records["magic"] != TOF_MAGIC)
    if bad.size:
        raise FormatError(f"{path}: frame {int(bad[0]) + 1} of {count} lacks the magic number "
                          f"{TOF_MAGIC}; the file is damaged.")
    return records


def convert_tof(src: str | Path, out: str | Path, fps: float | None = None) -> dict:
    """Write the recording of a Stanford ToF `*.cal.bin` file; returns its meta."""
    src = Path(src)
    records = read_tof(src)
    sample = np.asarray(records["xyz"][:10])
    fit = fit_camera(sample, TOF_DIMS, str(src))
    unit = _to_millimetres(sample[..., 2])
    depth = np.stack([_depth_mm(fit.image(r["xyz"][:, 2:3])[..., 0], unit) for r in records])
    amplitude = np.stack([fit.image(r["amp"][:, None])[..., 0] for r in records])

    markers = np.asarray(records["markers"])
    in_use = np.arange(TOF_MARKERS) < np.clip(records["n_markers"], 0, TOF_MARKERS)[:, None]
    ids = np.unique(markers["id"][in_use]).astype(np.int32)
    seen = in_use & (markers["cond"] >= 0)
    marker_unit = _to_millimetres(np.linalg.norm(markers["pos"][seen], axis=-1))
    gt = np.full((len(records), len(ids), 3), np.nan, np.float32)
    frame_i, slot = np.nonzero(seen)
    column = np.searchsorted(ids, markers["id"][frame_i, slot])
    gt[frame_i, column] = fit.to_camera(markers["pos"][frame_i, slot]) * (marker_unit / 1000.0)

    times, rate, clock = _times(np.asarray(records["frame"]), np.asarray(records["timestamp"]), 25.0, fps)
    meta = {"sensor": "SR4000", "fps": rate, "source": str(src), "format": "stanford-tof",
            "record_bytes": records.dtype.itemsize, "times_from": clock,
            **_fit_meta(fit, unit, marker_unit)}
    _save(out, depth, fit, times, meta, amplitude, {"gt_markers": gt, "gt_marker_ids": ids})
    return meta


def read_eval(path: str | Path) -> np.ndarray:
    """The records of an EVAL `seq_*.bin` file (memory-mapped), after checking its size."""
    path = Path(path)
    _, count = _records(path, (EVAL_RECORD,), False, "Stanford EVAL (seq_*.bin)")
    return np.memmap(path, dtype=eval_dtype(), mode="r", shape=(count,))


def convert_eval(src: str | Path, out: str | Path, fps: float | None = None) -> dict:
    """Write the recording of a Stanford EVAL `seq_*.bin` file; returns its meta."""
    src = Path(src)
    records = read_eval(src)
    sample = np.asarray(records["xyz"][:10])
    fit = fit_camera(sample, EVAL_DIMS, str(src))
    unit = _to_millimetres(sample[..., 2])
    depth = np.stack([_depth_mm(fit.image(r["xyz"][:, 2:3])[..., 0], unit) for r in records])

    positions = np.asarray(records["markers"], dtype=np.float32)
    seen = (np.asarray(records["seen"]) != 0) & np.isfinite(positions).all(axis=-1)
    marker_unit = _to_millimetres(np.linalg.norm(positions[seen], axis=-1))
    markers = np.where(seen[..., None], fit.to_camera(positions) * (marker_unit / 1000.0), np.nan)
    joints = fit.to_camera(np.asarray(records["joints"], dtype=np.float32)) * (marker_unit / 1000.0)
    names = [n.split(b"\0", 1)[0].decode("ascii", "replace") for n in records[0]["names"]]

    times, rate, clock = _times(np.asarray(records["frame"]), np.asarray(records["timestamp"]), 30.0, fps)
    meta = {"sensor": "unknown", "fps": rate, "source": str(src), "format": "stanford-eval",
            "times_from": clock, **_fit_meta(fit, unit, marker_unit)}
    extras = {
        "gt_markers": markers.astype(np.float32),
        "gt_marker_ids": np.arange(EVAL_MARKERS, dtype=np.int32),
        "gt_marker_names": np.array(names, dtype=np.str_),
        "gt_eval_joints": joints.astype(np.float32),
    }
    _save(out, depth, fit, times, meta, None, extras)
    return meta
