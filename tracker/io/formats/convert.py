"""Converting camera datasets into the contract's recording file (`python -m tracker convert`).

Each reader lives in its own module: `png` (folders of 16-bit depth PNGs), `stanford` (the
Stanford time-of-flight `*.cal.bin` files of CVPR 2010 and the EVAL `seq_*.bin` files of ECCV
2012) and `utd_mhad` (UTD-MHAD's Kinect v1 `*_depth.mat` files). This module picks one from the
source's name.
"""

from __future__ import annotations

from pathlib import Path

from tracker.io.formats import FormatError

FORMATS = ("png", "stanford-tof", "stanford-eval", "utd-mhad")


def detect_format(src: str | Path) -> str:
    """The reader for `src`: a folder is PNGs, `*.cal.bin` Stanford ToF, other `.bin` EVAL,
    `.mat` UTD-MHAD."""
    src = Path(src)
    if src.is_dir():
        return "png"
    if not src.exists():
        raise FormatError(f"{src} does not exist; pass a PNG folder, a .cal.bin, a seq_*.bin or a .mat file.")
    if src.name.endswith(".cal.bin"):
        return "stanford-tof"
    if src.suffix == ".bin":
        return "stanford-eval"
    if src.suffix == ".mat":
        return "utd-mhad"
    raise FormatError(
        f"cannot tell the format of {src} from its name; pass --format {' or '.join(FORMATS)}."
    )


def convert(
    src: str | Path,
    out: str | Path,
    fmt: str | None = None,
    intrinsics: str | None = None,
    depth_scale_mm: float | None = None,
    fps: float | None = None,
    sensor: str | None = None,
) -> dict:
    """Convert `src` to the recording `out`; returns the recording's meta.

    `intrinsics` and `depth_scale_mm` apply to PNG folders only (the Stanford files carry
    their own geometry); `fps` overrides the frame times a source would give.
    """
    fmt = fmt or detect_format(src)
    if fmt == "png":
        from tracker.io.formats.png import convert_png_folder

        return convert_png_folder(src, out, intrinsics, depth_scale_mm, fps, sensor)
    if intrinsics is not None or depth_scale_mm is not None:
        raise FormatError(
            f"--intrinsics and --depth-scale apply to PNG folders; a {fmt} file carries its own geometry."
        )
    if fmt == "utd-mhad":
        from tracker.io.formats.utd_mhad import convert_utd_mhad

        return convert_utd_mhad(src, out, fps)
    from tracker.io.formats.stanford import convert_eval, convert_tof

    if fmt == "stanford-tof":
        return convert_tof(src, out, fps)
    if fmt == "stanford-eval":
        return convert_eval(src, out, fps)
    raise FormatError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}.")
