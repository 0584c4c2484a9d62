"""Joint trajectories as CSV: one row per frame, x, y, z per contract joint (metres, camera frame).

Shared by `python -m tracker export --format csv` and the web app's export, so both write the
same columns. An unknown coordinate is an empty cell.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np

from tracker.io.recording import JOINT_NAMES
from tracker.io.results import TrackResult


def joints_csv(
    joints: np.ndarray,
    times: np.ndarray | None = None,
    columns: Mapping[str, Sequence[object]] | None = None,
) -> str:
    """(T, 16, 3) joints -> CSV text: frame, time_s (when given), `columns` in order, then
    `<joint>_x, <joint>_y, <joint>_z` for each vocabulary joint (5 decimals)."""
    columns = dict(columns or {})
    header = ["frame"] + (["time_s"] if times is not None else []) + list(columns)
    header += [f"{j}_{a}" for j in JOINT_NAMES for a in "xyz"]
    out = io.StringIO()
    out.write(",".join(header) + "\n")
    for i in range(joints.shape[0]):
        cells = [str(i)] + ([f"{times[i]:.6f}"] if times is not None else [])
        cells += [str(values[i]) for values in columns.values()]
        cells += ["" if np.isnan(v) else f"{v:.5f}" for v in joints[i].ravel()]
        out.write(",".join(cells) + "\n")
    return out.getvalue()


def result_csv(result: TrackResult, times: np.ndarray | None = None) -> str:
    """A result's joints with an `estimated` mask (1 where all 16 joints are known) and, when the
    result has it, the tracker's `status` per frame."""
    estimated = np.isfinite(result.joints).all(axis=(1, 2)).astype(int)
    columns: dict[str, Sequence[object]] = {}
    if "status" in result.extras:
        columns["status"] = [str(s) for s in result.extras["status"]]
    columns["estimated"] = list(estimated)
    return joints_csv(result.joints, times, columns)
