"""Left/right flips: frames where the estimate has the subject's sides swapped.

A depth tracker sees a silhouette, and a person seen from the front and from behind, or with the
legs crossing, casts nearly the same one, so an estimate can settle with its left limbs where the
right ones are. Against ground truth that is told apart from an ordinary miss by swapping the
estimate's left and right labels: a flip is a frame where the swapped estimate is much nearer the
truth than the estimate as it is.
"""

from __future__ import annotations

import numpy as np

from tracker.io.recording import JOINT_NAMES

SIDE_JOINTS = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
GROUPS: dict[str, tuple[str, ...]] = {
    "body": SIDE_JOINTS,
    "arms": ("shoulder", "elbow", "wrist"),
    "legs": ("hip", "knee", "ankle"),
}
"""Which left/right joint pairs are swapped together: all of them, or one pair of limbs."""
MARGIN_M = 0.10  # the swap must bring the group's mean error down by at least this ...
RATIO = 0.5  # ... and to at most this share of what it was


def _pairs(group: tuple[str, ...]) -> tuple[list[int], list[int]]:
    return ([JOINT_NAMES.index(f"left_{j}") for j in group], [JOINT_NAMES.index(f"right_{j}") for j in group])


def swap_sides(joints: np.ndarray, group: str = "body") -> np.ndarray:
    """(..., 16, 3) joints with the left and right labels of `group`'s joints exchanged."""
    left, right = _pairs(GROUPS[group])
    out = np.array(joints, copy=True)
    out[..., left, :], out[..., right, :] = joints[..., right, :], joints[..., left, :]
    return out


def side_errors(estimate: np.ndarray, truth: np.ndarray,
                group: str = "body") -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Mean error (metres, (T,)) of `group`'s joints as estimated and with the sides swapped;
    NaN where the estimate or the truth is missing."""
    left, right = _pairs(GROUPS[group])
    idx = left + right
    as_is = np.linalg.norm(estimate[:, idx] - truth[:, idx], axis=-1).mean(axis=1)
    swapped = np.linalg.norm(swap_sides(estimate, group)[:, idx] - truth[:, idx], axis=-1).mean(axis=1)
    return as_is, swapped


def flipped_frames(estimate: np.ndarray, truth: np.ndarray, group: str = "body") -> np.ndarray:
    """(T,) bool: frames where swapping `group`'s sides lowers its mean error by MARGIN_M or more
    and to RATIO of it or less."""
    as_is, swapped = side_errors(np.asarray(estimate, np.float64), np.asarray(truth, np.float64), group)
    with np.errstate(invalid="ignore"):
        return (as_is - swapped >= MARGIN_M) & (swapped <= RATIO * as_is)


def count_flips(estimate: np.ndarray, truth: np.ndarray) -> dict[str, int]:
    """Flipped frames per group: whole body (all pairs swapped), arms only, legs only."""
    return {g: int(flipped_frames(estimate, truth, g).sum()) for g in GROUPS}
