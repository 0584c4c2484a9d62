"""Accuracy and speed of a track result against a recording's ground truth (`evaluate`).

The scores are those of shared/CONTRACT.md section 3: the mean 3-D error in millimetres and
P@10cm, the fraction of joints within 100 mm of ground truth, over the joint-frames that have
ground truth. A joint-frame with ground truth but no estimate (NaN) counts as a miss for P@10cm
and is left out of the mean error, so abstaining cannot hide from P@10cm; `missing` counts them.
Joints the recording has no ground truth for are left out altogether.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from tracker.io.recording import JOINT_NAMES, Recording, gt_in_vocabulary, load_recording
from tracker.io.results import TrackResult, load_result
from tracker.io.text import significant

THRESHOLD_MM = 100.0
"""P@10cm's radius; an error of exactly this much counts as within."""


class EvaluationError(ValueError):
    """A result and a recording that cannot be scored together."""


def evaluate(result: TrackResult, recording: Recording) -> dict[str, Any]:
    """Score `result` against `recording`'s ground truth; the dict `evaluate --json` prints.

    Keys: mean_error_mm, p_at_10cm, per_joint (joint name -> mean_error_mm, p_at_10cm, frames,
    missing; every vocabulary joint, in order), frames (frames with any ground truth), fps
    (result frames per second of tracker time), median_fps and missing. A score with nothing to
    average over (no estimate, no ground truth, zero time) is None, which JSON writes as null.
    """
    where = "the recording" if recording.path is None else f"recording '{recording.path}'"
    if recording.gt_joints is None:
        raise EvaluationError(
            f"Cannot evaluate: {where} has no ground truth; evaluate needs a recording with "
            "gt_joints and gt_joint_names, such as one from `python -m tracker generate`."
        )
    if len(result) != len(recording):
        raise EvaluationError(
            f"Cannot evaluate: the result has {len(result)} frames but {where} has "
            f"{len(recording)}; evaluate the result that track wrote for this recording."
        )
    gt = gt_in_vocabulary(recording).astype(np.float64)
    estimate = result.joints.astype(np.float64)
    has_gt = np.isfinite(gt).all(axis=-1)  # (T, 16)
    if not has_gt.any():
        raise EvaluationError(
            f"Cannot evaluate: every ground-truth position in {where} is NaN; evaluate needs "
            "a recording with known joint positions."
        )
    scored = has_gt & np.isfinite(estimate).all(axis=-1)
    error_mm = np.linalg.norm(estimate - gt, axis=-1) * 1000.0
    within = scored & (error_mm <= THRESHOLD_MM)

    missing = has_gt & ~scored
    per_joint = {
        name: {
            **_scores(has_gt[:, j], scored[:, j], within[:, j], error_mm[:, j]),
            "frames": int(has_gt[:, j].sum()),
            "missing": int(missing[:, j].sum()),
        }
        for j, name in enumerate(JOINT_NAMES)
    }
    seconds = result.frame_seconds
    total, median = float(seconds.sum()), float(np.median(seconds))
    return {
        **_scores(has_gt, scored, within, error_mm),
        "per_joint": per_joint,
        "frames": int(has_gt.any(axis=1).sum()),
        "fps": len(result) / total if total > 0 else None,
        "median_fps": 1.0 / median if median > 0 else None,
        "missing": int(missing.sum()),
    }


def _scores(
    has_gt: np.ndarray, scored: np.ndarray, within: np.ndarray, error_mm: np.ndarray
) -> dict[str, float | None]:
    """Mean error over the scored joint-frames and P@10cm over all with ground truth."""
    n_gt = int(has_gt.sum())
    return {
        "mean_error_mm": float(error_mm[scored].mean()) if scored.any() else None,
        "p_at_10cm": int(within.sum()) / n_gt if n_gt else None,
    }


def format_report(metrics: dict[str, Any]) -> str:
    """The metrics as a per-joint table and one overall line, for a person to read."""

    def number(value: float | None, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    def rate(value: float | None) -> str:  # significant digits: a slow 0.04 fps must not read 0.0
        return "-" if value is None else significant(value)

    lines = [f"{'joint':<16}{'mean mm':>9}{'P@10cm':>9}{'frames':>8}{'missing':>9}"]
    for name, s in metrics["per_joint"].items():
        lines.append(
            f"{name:<16}{number(s['mean_error_mm'], '.1f'):>9}{number(s['p_at_10cm'], '.1%'):>9}"
            f"{s['frames']:>8}{s['missing']:>9}"
        )
    lines.append(
        f"overall: mean error {number(metrics['mean_error_mm'], '.1f')} mm, "
        f"P@10cm {number(metrics['p_at_10cm'], '.1%')} over {metrics['frames']} frames with "
        f"ground truth ({metrics['missing']} joint-frames without an estimate); tracker "
        f"{rate(metrics['fps'])} fps (median {rate(metrics['median_fps'])})"
    )
    return "\n".join(lines)


def run_evaluate(
    result_path: str | os.PathLike[str], recording_path: str | os.PathLike[str], as_json: bool
) -> str:
    """What `python -m tracker evaluate RESULT RECORDING [--json]` prints.

    Raises ResultError, RecordingError or EvaluationError (all ValueError) with one sentence.
    """
    metrics = evaluate(load_result(result_path), load_recording(recording_path))
    return json.dumps(metrics) if as_json else format_report(metrics)
