"""BVH motion of a result: the fitted body's 18 parts as joints, one rotation per part per frame.

Offsets come from the body the result was tracked with (its `body_shape`), in centimetres,
in the y-up export frame of tracker/io/export/pose.py; the zero pose is the body's rest pose
(arms 45 degrees below horizontal, legs straight), facing +z. The root (pelvis, the midpoint
of the hips) has position channels; every joint rotates in Z, X, Y order. The head, hands and
feet end in End Sites at the crown, fingertips and toes. Frames without an estimate hold the
last pose (export_pose); the CSV export says which frames those are.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.io.export.pose import AnimationPoses
from tracker.model.skeleton import PARENTS, PART_NAMES, bone_ends

CM_PER_M = 100.0
_LEAVES = {"head", "l_hand", "r_hand", "l_foot", "r_foot"}


def _children(part: int) -> list[int]:
    return [b for b, p in enumerate(PARENTS) if p == part]


def bvh_text(poses: AnimationPoses) -> str:
    """The BVH file of `poses` as text."""
    offsets = poses.offsets * CM_PER_M
    ends = bone_ends(poses.body.skeleton) * CM_PER_M
    lines: list[str] = ["HIERARCHY"]
    order: list[int] = []

    def vec(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def joint(b: int, depth: int) -> None:
        pad = "  " * depth
        order.append(b)
        lines.append(f"{pad}{'ROOT' if b == 0 else 'JOINT'} {PART_NAMES[b]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {vec(offsets[b])}")
        position = "Xposition Yposition Zposition " if b == 0 else ""
        count = 6 if b == 0 else 3
        lines.append(f"{pad}  CHANNELS {count} {position}Zrotation Xrotation Yrotation")
        for child in _children(b):
            joint(child, depth + 1)
        if PART_NAMES[b] in _LEAVES:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {vec(ends[b])}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    joint(0, 0)
    n = len(poses)
    rot = poses.local_rotations[:, order]
    euler = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True).reshape(n, -1)
    values = np.concatenate([poses.root_positions * CM_PER_M, euler], axis=1)
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / poses.fps:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return "\n".join(lines) + "\n"


def write_bvh(path: str | os.PathLike[str], poses: AnimationPoses) -> None:
    """Write the BVH file of `poses` to `path`."""
    Path(path).write_text(bvh_text(poses))
