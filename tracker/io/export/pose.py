"""A result's poses made ready for animation files (BVH, glTF): gaps filled, axes turned y up.

Animation formats need a pose in every frame and expect y up, so exporters share this:

- Frames without an estimate (NaN state) hold the last estimated pose; frames before the first
  estimate take the first one. `estimated` says which frames were really tracked.
- The export frame is the camera frame turned 180 degrees about x: x right, y up, z from the
  scene towards the camera (metres; the camera sits at the origin looking along -z). A subject
  facing the camera then faces +z with +x on their left, as BVH and glTF expect, and the body's
  rest pose (tracker/model/body.py) is the export's rest pose with no rotation at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from tracker.io.results import TrackResult, result_shape
from tracker.model.body import BodyModel
from tracker.model.skeleton import PARENTS

CAMERA_TO_EXPORT = np.diag([1.0, -1.0, -1.0])
"""Camera frame (x right, y down, z forward) -> export frame (x right, y up, z backward)."""


class ExportError(ValueError):
    """A result that cannot be exported; the message is one sentence."""


@dataclass(frozen=True, eq=False)
class AnimationPoses:
    """Per-frame poses of one result for animation files.

    states: (T, D) float64 with gaps held; estimated: (T,) bool; fps: frames per second.
    """

    body: BodyModel
    states: np.ndarray
    estimated: np.ndarray
    fps: float

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @cached_property
    def local_rotations(self) -> np.ndarray:
        """(T, B, 3, 3) each part's rotation relative to its parent; the root's in the export frame."""
        rot = self.body.local_rotations(self.states)
        rot[:, 0] = CAMERA_TO_EXPORT @ rot[:, 0]
        return rot

    @cached_property
    def root_positions(self) -> np.ndarray:
        """(T, 3) pelvis in the export frame, metres."""
        return self.states[:, :3] @ CAMERA_TO_EXPORT.T

    @cached_property
    def world_transforms(self) -> np.ndarray:
        """(T, B, 4, 4) part transforms in the export frame."""
        turn = np.eye(4)
        turn[:3, :3] = CAMERA_TO_EXPORT
        return turn @ self.body.world_transforms(self.states)

    @property
    def offsets(self) -> np.ndarray:
        """(B, 3) each part's joint relative to its parent's in the rest pose (root: zeros)."""
        origins = self.body.skeleton.joint_origins
        parents = np.array(PARENTS)
        return origins - np.where(parents[:, None] >= 0, origins[parents], 0.0)


def animation_poses(result: TrackResult, fps: float) -> AnimationPoses:
    """The result's poses with gaps held (see the module docstring), on the body it was fitted with."""
    if not fps > 0:
        raise ExportError(f"the frame rate must be positive, not {fps}.")
    states = result.state.astype(np.float64)
    estimated = np.isfinite(states).all(axis=1)
    if not estimated.any():
        raise ExportError("the result has no frame with an estimate, so there is no motion to export.")
    # Index of the last estimated frame at or before each frame (the first one before any).
    last = np.maximum.accumulate(np.where(estimated, np.arange(len(states)), -1))
    held = states[np.where(last >= 0, last, np.flatnonzero(estimated)[0])]
    return AnimationPoses(BodyModel(result_shape(result)), held, estimated, float(fps))
