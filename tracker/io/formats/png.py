"""Folders of 16-bit PNG depth images (Kinect, RealSense, TUM RGB-D style) as recordings.

A folder holds one single-channel 16-bit PNG per frame; a pixel's value times the depth scale
is the z depth in millimetres (Kinect and RealSense tools save millimetres, scale 1; the TUM
RGB-D benchmark saves 5000 units per metre, scale 0.2), 0 = no return. PNGs carry no camera,
so the intrinsics come from the command line (`fx,fy,cx,cy`) or a small JSON file
(`{"fx": .., "fy": .., "cx": .., "cy": ..}`, optionally `depth_scale`, `fps`, `sensor`), by
default `intrinsics.json` in the folder. Frame times come from a TUM-style `depth.txt`
("timestamp path" per line, `#` comments) in the folder or its parent when there is one and
`fps` is not passed, otherwise from `fps` (else the JSON's, else 30); the first frame is time 0
(its original time goes to meta).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.io.formats import FormatError
from tracker.io.recording import Intrinsics, RecordingError, save_recording

TUM_DEPTH_SCALE_MM = 0.2
"""TUM RGB-D depth PNGs store 5000 units per metre."""


@dataclass(frozen=True)
class PngSequence:
    """The frames of a PNG folder: files in order, their times (s, first = 0), the camera."""

    paths: tuple[Path, ...]
    times: np.ndarray
    intrinsics: tuple[float, ...]
    depth_scale_mm: float
    meta: dict


def parse_intrinsics(text: str) -> dict:
    """`fx,fy,cx,cy` or the path of a JSON file -> dict with fx, fy, cx, cy (and any extras)."""
    parts = text.split(",")
    if len(parts) == 4:
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError:
            raise FormatError(f"--intrinsics {text!r} is not four numbers fx,fy,cx,cy.") from None
        return {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    return _intrinsics_file(Path(text))


def _intrinsics_file(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise FormatError(
            f"cannot read intrinsics file {path} ({exc.strerror}); pass --intrinsics fx,fy,cx,cy "
            "or a JSON file with fx, fy, cx, cy."
        ) from None
    except json.JSONDecodeError as exc:
        raise FormatError(f"intrinsics file {path} is not valid JSON ({exc}).") from None
    if not isinstance(data, dict) or not all(
        isinstance(data.get(k), int | float) for k in ("fx", "fy", "cx", "cy")
    ):
        raise FormatError(f"intrinsics file {path} must be a JSON object with numbers fx, fy, cx, cy.")
    return data


def _natural_key(path: Path) -> list:
    """Sort frame_2.png before frame_10.png."""
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", path.name)]


def _depth_list(folder: Path) -> tuple[list[Path], np.ndarray] | None:
    """The frames and times of a TUM-style depth.txt in `folder` or its parent, if any."""
    for base in (folder, folder.parent):
        listing = base / "depth.txt"
        if not listing.is_file():
            continue
        paths, times = [], []
        for n, line in enumerate(listing.read_text().splitlines(), start=1):
            words = line.split()
            if not words or words[0].startswith("#"):
                continue
            try:
                times.append(float(words[0]))
                paths.append(base / words[1])
            except (ValueError, IndexError):
                raise FormatError(f"{listing} line {n} is not 'timestamp path'.") from None
        return paths, np.asarray(times, dtype=np.float64)
    return None


def scan_png_folder(
    folder: str | Path,
    intrinsics: str | None = None,
    depth_scale_mm: float | None = None,
    fps: float | None = None,
    sensor: str | None = None,
) -> PngSequence:
    """Find a PNG folder's frames, times and camera without reading the images yet."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"{folder} is not a folder of depth PNGs.")
    if intrinsics is not None:
        camera = parse_intrinsics(intrinsics)
    elif (folder / "intrinsics.json").is_file():
        camera = _intrinsics_file(folder / "intrinsics.json")
    else:
        raise FormatError(
            f"{folder} has no intrinsics.json; pass --intrinsics fx,fy,cx,cy (pixels) or a JSON file."
        )
    listed = _depth_list(folder)
    if listed is not None:
        paths, stamps = listed
        default_scale = TUM_DEPTH_SCALE_MM
    else:
        paths = sorted(folder.glob("*.png"), key=_natural_key)
        stamps = None
        default_scale = 1.0
    if not paths:
        raise FormatError(f"{folder} holds no .png files.")
    scale = depth_scale_mm if depth_scale_mm is not None else camera.get("depth_scale", default_scale)
    if stamps is None or fps is not None:  # --fps replaces depth.txt's times
        rate = float(fps if fps is not None else camera.get("fps", 30.0))
        if not rate > 0:
            raise FormatError(f"the frame rate must be positive, not {rate}.")
        times = np.arange(len(paths)) / rate
        start = 0.0
    else:
        if np.any(np.diff(stamps) <= 0):
            bad = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
            raise FormatError(f"depth.txt times must increase but entry {bad} does not ({stamps[bad]}).")
        start = float(stamps[0])
        times = stamps - start
        rate = (len(times) - 1) / times[-1] if len(times) > 1 else float(camera.get("fps", 30.0))
    if not float(scale) > 0:
        raise FormatError(f"the depth scale must be positive millimetres per unit, not {scale}.")
    k = tuple(float(camera[key]) for key in ("fx", "fy", "cx", "cy"))
    meta = {
        "sensor": sensor or camera.get("sensor", "unknown"),
        "fps": float(rate),
        "source": str(folder),
        "format": "png16",
        "depth_scale_mm": float(scale),
        "start_time": start,
    }
    return PngSequence(tuple(paths), times, k, float(scale), meta)


def read_depth_png(path: Path, depth_scale_mm: float) -> np.ndarray:
    """One PNG as uint16 millimetres (H, W); values past 65,535 mm become 0 (no return)."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FormatError(f"{path} is missing or not a readable PNG.")
    if image.dtype != np.uint16 or image.ndim != 2:
        raise FormatError(
            f"{path} is a {image.dtype} image with {1 if image.ndim == 2 else image.shape[2]} "
            "channel(s); depth frames must be single-channel 16-bit PNGs."
        )
    if depth_scale_mm == 1.0:
        return image
    mm = np.rint(image * depth_scale_mm)
    return np.where(mm <= 65535, mm, 0).astype(np.uint16)


def iter_depth(seq: PngSequence) -> Iterator[np.ndarray]:
    """Each frame's depth in millimetres, checking that every frame has the first one's size."""
    size = None
    for path in seq.paths:
        depth = read_depth_png(path, seq.depth_scale_mm)
        if size is None:
            size = depth.shape
        elif depth.shape != size:
            raise FormatError(f"{path} is {depth.shape[1]}x{depth.shape[0]} but the first frame is "
                              f"{size[1]}x{size[0]}; a recording has one image size.")
        yield depth


def intrinsics_of(seq: PngSequence, width: int, height: int) -> Intrinsics:
    """The folder's camera for images of the given size."""
    fx, fy, cx, cy = seq.intrinsics
    return Intrinsics(fx, fy, cx, cy, width, height)


def convert_png_folder(
    folder: str | Path,
    out: str | Path,
    intrinsics: str | None = None,
    depth_scale_mm: float | None = None,
    fps: float | None = None,
    sensor: str | None = None,
) -> dict:
    """Write the contract recording of a PNG folder to `out`; returns its meta."""
    seq = scan_png_folder(folder, intrinsics, depth_scale_mm, fps, sensor)
    depth = np.stack(list(iter_depth(seq)))
    try:
        save_recording(out, depth, seq.intrinsics, seq.times, seq.meta)
    except RecordingError as exc:
        raise FormatError(str(exc)) from None
    return seq.meta
