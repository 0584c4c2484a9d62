"""Finding a lost limb where the subject is left unexplained.

A limb the climb has lost (a forearm flung out, a shin folded behind its thigh) leaves a patch
of the subject that no part of the body covers, or that the body covers only from well behind.
The patch says where the limb went. Of a dense grid of each limb's poses (every shoulder and
elbow, or hip and knee, freedom inside the limits) the few whose bones pass nearest the patch's
points are climbed from. The grid is ranked by that geometry, not by the likelihood: unclimbed,
a pose near a thin limb scores badly (its pixels a little off cost twice). The grid's joints are
kept in the frame of the limb's parent part, so ranking thousands of poses is a few matrix
products per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from tracker.io.recording import Intrinsics
from tracker.model.body import BodyModel
from tracker.model.limb_poses import RESTART_JOINTS, RESTART_LIBRARY, arm_grid, grid_poses, leg_grid
from tracker.model.skeleton import DOF_NAMES, DOFS, PARENTS

DISTINCT_M = 0.15  # poses kept per recovery differ by this much (middle and end joints together)


def unexplained_patch(residual: np.ndarray, subject_depth: np.ndarray, truncation_m: float,
                      min_px: int) -> np.ndarray | None:  # fmt: skip
    """The largest connected patch (H x W bool) of subject pixels the pose leaves unexplained,
    or None when it is smaller than `min_px`.

    Unexplained: no body there, or the body a truncation or more behind the subject. A 3 x 3
    opening first drops the one-pixel slivers along every silhouette edge.
    """
    off = np.abs(np.nan_to_num(residual)) >= truncation_m * 0.999
    bad = (off & (subject_depth > 0)).astype(np.uint8)
    opened = cv2.morphologyEx(bad, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if count < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[largest, cv2.CC_STAT_AREA] < min_px:
        return None
    return labels == largest


@dataclass(frozen=True)
class LimbGrid:
    """One limb's grid of poses and where they put its joints.

    limb: index into RESTART_LIBRARY (whose climb steps and parts it shares); dofs: the
    freedoms set; poses: G x len(dofs); parent: the part above the limb's first freedom;
    local: G x 3 x 3 root, middle and end joints in that part's frame (homogeneous-free).
    """

    limb: int
    dofs: list[int]
    poses: np.ndarray
    parent: int
    local: np.ndarray


def limb_grids(model: BodyModel) -> list[LimbGrid]:
    """Every limb's grid (`arm_grid`, `leg_grid`) for this body (half a second: once per body)."""
    grids = []
    for k, (library_dofs, _) in enumerate(RESTART_LIBRARY):
        name = DOF_NAMES[library_dofs[0]]
        dofs, points = (arm_grid if "shoulder" in name else leg_grid)(name[0])
        poses = grid_poses(dofs, points)
        states = np.repeat(model.standing_state()[None], len(poses), axis=0)
        states[:, dofs] = poses
        world = model.world_transforms(states)
        joints = model.joints(states, world)[:, RESTART_JOINTS[k]]
        parent = PARENTS[DOFS[dofs[0]].part]
        inverse = np.linalg.inv(world[0, parent])  # the parent does not move with the limb
        local = np.einsum("ab,njb->nja", inverse[:3, :3], joints) + inverse[:3, 3]
        grids.append(LimbGrid(k, dofs, poses, parent, local))
    return grids


@numba.njit(cache=True, nogil=True)
def _mean_bone_distance(points: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Per pose (N, 3 joints, 3): the mean over the P x 3 points of the distance to the nearer of
    its two bones (joint 0 to 1, 1 to 2) -> (N,). One pass, no N x P temporaries: an arm's grid
    has 6,120 poses."""
    out = np.empty(len(at))
    for n in range(len(at)):
        total = 0.0
        for p in range(len(points)):
            best = np.inf
            for bone in range(2):
                a, b = at[n, bone], at[n, bone + 1]
                ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
                q0, q1, q2 = points[p, 0] - a[0], points[p, 1] - a[1], points[p, 2] - a[2]
                t = (q0 * ab0 + q1 * ab1 + q2 * ab2) / max(ab0 * ab0 + ab1 * ab1 + ab2 * ab2, 1e-12)
                t = min(max(t, 0.0), 1.0)
                d0, d1, d2 = q0 - t * ab0, q1 - t * ab1, q2 - t * ab2
                best = min(best, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
            total += best
        out[n] = total / max(len(points), 1)
    return out


def recovery_candidates(model: BodyModel, grids: list[LimbGrid], state: np.ndarray,
                        patch: np.ndarray, subject_depth: np.ndarray, intrinsics: Intrinsics,
                        keep: int) -> list[tuple[int, list[int], np.ndarray]]:  # fmt: skip
    """Up to `keep` distinct grid poses (over all limbs) whose bones pass nearest the patch's
    points, as (limb, dofs, K x len(dofs) values) per limb that has any.

    Nearness is the mean distance of the patch's points to the limb's two bones; of poses
    within DISTINCT_M of a better one only the better is kept.
    """
    points = intrinsics.backproject(np.where(patch, subject_depth, 0.0))[patch]
    if len(points) > 200:  # the mean distance needs no more
        points = points[:: int(np.ceil(len(points) / 200))]
    world = model.world_transforms(state[None])[0]
    ranked = []
    for g in grids:
        w = world[g.parent]
        at = np.einsum("ab,njb->nja", w[:3, :3], g.local) + w[:3, 3]
        near = _mean_bone_distance(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(at))
        ranked += [(float(near[i]), g, i, at[i, 1:].ravel()) for i in np.argsort(near)[: 4 * keep]]
    ranked.sort(key=lambda r: r[0])
    chosen: list[tuple[LimbGrid, int, np.ndarray]] = []
    for _, g, i, feature in ranked:
        if len(chosen) == keep:
            break
        if all(c.limb != g.limb or np.linalg.norm(f - feature) > DISTINCT_M for c, _, f in chosen):
            chosen.append((g, i, feature))
    return [(g.limb, g.dofs, g.poses[[i for c, i, _ in chosen if c is g]])
            for g in grids if any(c is g for c, _, _ in chosen)]  # fmt: skip
