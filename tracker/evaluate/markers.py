"""Scoring a track result against marker positions (`python -m tracker evaluate --markers`).

Markers sit on the skin, not at the contract's joint centres, so they cannot be compared with
`joints` directly. Each marker is instead assumed rigidly attached to one body part: over the
first `fit_frames` frames, the part whose bone (joint to child joint, or to the fingertip, toe
or crown) passes nearest the marker on average is taken, and the marker's offset in that
part's frame is the mean of its offsets there. The fitted offsets then predict every later
frame's marker from the tracked pose, and those frames are scored with the contract's
measures: mean 3-D error (mm) and P@10cm. As in `evaluate`, a marker seen in a frame without
an estimate counts as a miss for P@10cm and is left out of the mean. The fitting frames are
not scored (the fit would flatter them).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from tracker.evaluate.joints import THRESHOLD_MM, EvaluationError
from tracker.io.npzfile import read_npz
from tracker.io.results import TrackResult, load_result, result_shape
from tracker.model.body import BodyModel
from tracker.model.skeleton import PART_NAMES, bone_ends

DEFAULT_FIT_FRAMES = 25


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from (..., 3) points to segments a-b (broadcast)."""
    ab = b - a
    t = np.clip(np.einsum("...i,...i->...", points - a, ab) / np.einsum("...i,...i->...", ab, ab), 0, 1)
    return np.linalg.norm(points - (a + t[..., None] * ab), axis=-1)


def fit_marker_offsets(
    world: np.ndarray, markers: np.ndarray, ends: np.ndarray, fit_frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each marker's part (M,) (-1 when never seen with a pose in the fit window) and offset (M, 3).

    world: (T, B, 4, 4) part transforms, NaN where there is no estimate; markers: (T, M, 3),
    NaN where unseen; ends: (B, 3) from tracker.model.skeleton.bone_ends.
    """
    w, m = world[:fit_frames], markers[:fit_frames]
    rot, origin = w[..., :3, :3], w[..., :3, 3]  # (F, B, 3, 3), (F, B, 3)
    tip = np.einsum("fbij,bj->fbi", rot, ends) + origin
    usable = np.isfinite(m).all(axis=-1) & np.isfinite(origin).all(axis=(-1, -2))[:, None]  # (F, M)
    dist = _segment_distance(m[:, :, None], origin[:, None], tip[:, None])  # (F, M, B)
    count = usable.sum(axis=0)
    mean_dist = np.where(usable[..., None], dist, 0.0).sum(axis=0) / np.maximum(count, 1)[:, None]
    parts = np.where(count > 0, np.argmin(mean_dist, axis=1), -1)
    offsets = np.full((markers.shape[1], 3), np.nan)
    for k in np.flatnonzero(parts >= 0):
        f = usable[:, k]
        r, t = rot[f, parts[k]], origin[f, parts[k]]
        offsets[k] = np.einsum("fji,fj->fi", r, m[f, k] - t).mean(axis=0)  # R^T (marker - t)
    return parts, offsets


def evaluate_markers(
    result: TrackResult, markers: np.ndarray, marker_ids: np.ndarray, fit_frames: int = DEFAULT_FIT_FRAMES
) -> dict[str, Any]:
    """Score `result` against (T, M, 3) markers (metres, camera frame, NaN = unseen).

    Keys: mean_error_mm, p_at_10cm, frames (scored frames with any marker), fit_frames, missing,
    per_marker (id -> part, mean_error_mm, p_at_10cm, frames, missing); None where nothing to
    average.
    """
    if markers.shape[0] != len(result):
        raise EvaluationError(
            f"Cannot evaluate: the result has {len(result)} frames but the markers {markers.shape[0]}; "
            "evaluate the result that track wrote for this recording."
        )
    if not 0 < fit_frames < len(result):
        raise EvaluationError(
            f"Cannot evaluate: --fit-frames must be between 1 and {len(result) - 1} (the frames left "
            f"are scored), not {fit_frames}."
        )
    body = BodyModel(result_shape(result))
    states = result.state.astype(np.float64)
    finite = np.isfinite(states).all(axis=1)
    world = np.full((len(result), body.n_parts, 4, 4), np.nan)
    if finite.any():
        world[finite] = body.world_transforms(states[finite])
    markers = markers.astype(np.float64)
    parts, offsets = fit_marker_offsets(world, markers, bone_ends(body.skeleton), fit_frames)

    w, m = world[fit_frames:], markers[fit_frames:]
    attached = w[:, np.maximum(parts, 0)]  # (T, M, 4, 4); unfitted markers are never scored
    predicted = np.einsum("tmij,mj->tmi", attached[..., :3, :3], offsets) + attached[..., :3, 3]
    has_gt = np.isfinite(m).all(axis=-1) & (parts >= 0)
    scored = has_gt & np.isfinite(predicted).all(axis=-1)
    error_mm = np.linalg.norm(predicted - m, axis=-1) * 1000.0  # NaN where either is unknown
    within = scored & (error_mm <= THRESHOLD_MM)

    def scores(gt: np.ndarray, ok: np.ndarray, hit: np.ndarray, err: np.ndarray) -> dict[str, Any]:
        return {"mean_error_mm": float(err[ok].mean()) if ok.any() else None,
                "p_at_10cm": int(hit.sum()) / int(gt.sum()) if gt.any() else None}

    per_marker = {
        str(int(marker_id)): {
            "part": PART_NAMES[parts[k]] if parts[k] >= 0 else None,
            **scores(has_gt[:, k], scored[:, k], within[:, k], error_mm[:, k]),
            "frames": int(has_gt[:, k].sum()),
            "missing": int((has_gt[:, k] & ~scored[:, k]).sum()),
        }
        for k, marker_id in enumerate(marker_ids)
    }
    return {
        **scores(has_gt, scored, within, error_mm),
        "frames": int(has_gt.any(axis=1).sum()),
        "fit_frames": fit_frames,
        "missing": int((has_gt & ~scored).sum()),
        "per_marker": per_marker,
    }


def load_markers(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """A recording's `gt_markers` (T, M, 3) and `gt_marker_ids` (M,)."""
    where = f"Recording '{path}'"
    arrays = read_npz(Path(path), where, EvaluationError, ("gt_markers", "gt_marker_ids"),
                      "convert the dataset again")
    if "gt_markers" not in arrays or "gt_marker_ids" not in arrays:
        raise EvaluationError(
            f"{where} has no marker ground truth (gt_markers, gt_marker_ids); --markers needs a "
            "recording converted from a Stanford dataset with `python -m tracker convert`."
        )
    markers, ids = arrays["gt_markers"], arrays["gt_marker_ids"]
    if markers.ndim != 3 or markers.shape[2] != 3 or ids.shape != (markers.shape[1],):
        raise EvaluationError(
            f"{where}: gt_markers is {markers.shape} and gt_marker_ids {ids.shape}, not (T, M, 3) and "
            "(M,); convert the dataset again."
        )
    return markers, ids


def format_marker_report(metrics: dict[str, Any]) -> str:
    """The marker scores as a table and one overall line, for a person to read."""

    def number(value: float | None, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    lines = [f"{'marker':<8}{'part':<13}{'mean mm':>9}{'P@10cm':>9}{'frames':>8}{'missing':>9}"]
    for marker_id, s in metrics["per_marker"].items():
        lines.append(
            f"{marker_id:<8}{s['part'] or '-':<13}{number(s['mean_error_mm'], '.1f'):>9}"
            f"{number(s['p_at_10cm'], '.1%'):>9}{s['frames']:>8}{s['missing']:>9}"
        )
    lines.append(
        f"overall: mean error {number(metrics['mean_error_mm'], '.1f')} mm, P@10cm "
        f"{number(metrics['p_at_10cm'], '.1%')} over {metrics['frames']} frames after the "
        f"{metrics['fit_frames']} fitting frames ({metrics['missing']} marker-frames without an estimate)"
    )
    return "\n".join(lines)


def run_evaluate_markers(
    result_path: str | os.PathLike[str], recording_path: str | os.PathLike[str], fit_frames: int,
    as_json: bool,
) -> str:
    """What `python -m tracker evaluate RESULT RECORDING --markers [--json]` prints."""
    markers, ids = load_markers(recording_path)
    metrics = evaluate_markers(load_result(result_path), markers, ids, fit_frames)
    return json.dumps(metrics) if as_json else format_marker_report(metrics)

