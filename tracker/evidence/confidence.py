"""Per-joint confidence in 0..1 from the evidence the tracker has for each joint.

A joint is as trustworthy as the depth pixels that pin down the body parts meeting at it. The
best pose is rendered anyway (Diagnostics.rendered, .residual), so for each part we count its
front-facing mesh vertices that land in the image, how many of those the rendered image shows
(not hidden behind another part: an arm behind the torso is seen by nobody), and how many of
those sit on subject pixels whose measured depth agrees with the body. A part the sensor does
not see is held only by the motion prior, and its joints get a low score even when they happen
to be right. Two ways a part can be wrong and still match pixels are caught as well: drawn a
few centimetres in front of or behind what it overlaps (the median offset of its pixels), and,
for the arms, laid over the torso while the real arm's pixels are left unexplained beside the
shoulder. A head, hand or foot detection that association accepted or found already explained
confirms its part and raises the score of the joints it carries. The thresholds are calibrated
on generated recordings (docs/benchmarks.md, Tracking quality)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from tracker.evidence.association import DetectionOutcome
from tracker.io.recording import JOINT_NAMES, Intrinsics
from tracker.model.skeleton import PARTS
from tracker.model.skin import SkinnedMesh

JOINT_PARTS: dict[str, tuple[str, ...]] = {
    "head": ("head",),
    "neck": ("head", "chest"),
    "chest": ("chest", "abdomen"),
    "pelvis": ("pelvis", "abdomen"),
    **{f"{word}_{joint}": tuple(f"{s}_{p}" if p not in ("chest", "pelvis") else p for p in parts)
       for s, word in (("l", "left"), ("r", "right"))
       for joint, parts in (("shoulder", ("upper_arm", "clavicle", "chest")),
                            ("elbow", ("upper_arm", "forearm")),
                            ("wrist", ("forearm", "hand")),
                            ("hip", ("thigh", "pelvis")),
                            ("knee", ("thigh", "shin")),
                            ("ankle", ("shin", "foot")))},
}  # fmt: skip
"""The parts whose pixels place each joint: the two it connects (three at the shoulder)."""

DETECTED_JOINTS: dict[str, tuple[str, ...]] = {
    "head": ("head", "neck"),
    "l_hand": ("left_wrist",), "r_hand": ("right_wrist",),
    "l_foot": ("left_ankle",), "r_foot": ("right_ankle",),
}  # fmt: skip
"""Joints a confirmed detection of a part vouches for."""

ARMS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    side: ((f"{s}_clavicle", f"{s}_upper_arm"), (f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"))
    for s, side in (("l", "left"), ("r", "right"))
}
"""Per arm: the parts at its root (where its reach is measured from) and the joints it carries."""

FACING_COS = 0.3  # vertices seen more obliquely than about 73 degrees are not counted
VISIBLE_M = 0.04  # rendered depth this near a vertex's depth: the vertex is what the pixel shows
MATCH_M = 0.06  # measured depth this near the rendered one: the data agree with the part
SEEN_LOW, SEEN_HIGH = 0.15, 0.55  # share of a joint's facing vertices seen and matching: 0 -> 1
OFFSET_LOW, OFFSET_HIGH = 0.02, 0.05  # median depth offset of the seen vertices (m): 1 -> 0
MIN_MEASURED = 3  # fewer measured vertices than this give no offset
MISSING_LOW, MISSING_HIGH = 0.08, 0.2  # unexplained subject within an arm's reach, in arm areas: 1 -> 0
ARM_WIDTH_M = 0.09  # an arm's area in view is about its length times this
DETECTION_CONFIDENCE = 0.85  # a confirmed detection vouches at least this much
LOST_FACTOR = 0.5  # frames the tracker counts as lost keep half their score


@dataclass(frozen=True)
class JointEvidence:
    """Per joint (16,), over the front-facing vertices of its parts inside the image: the share
    the rendered image shows (not hidden by another part), the share shown and matching the
    measured depth within MATCH_M, and the median residual (rendered - measured, metres, +T
    where it is drawn off the subject) of those shown: a part drawn a hand's breadth in front of
    or behind the surface it overlaps matches some pixels by chance but not on average (NaN:
    fewer than MIN_MEASURED shown). `missing` (arm joints only, else 0): the pixels of the patches
    the pose does not explain that come within the arm's reach of its shoulder, nearer it than
    the other arm's, in units of the arm's own area; an arm laid over the torso fits the
    torso's pixels, but the real arm's pixels are left over, a patch beside its shoulder."""

    visible: np.ndarray
    seen: np.ndarray
    offset: np.ndarray
    missing: np.ndarray


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit outward normals of a posed mesh, area-weighted over the adjacent faces."""
    v = vertices.astype(np.float64)
    face_n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    corners = faces.T.ravel()  # each face's normal goes to its three corners (bincount: no add.at)
    normals = np.stack([np.bincount(corners, weights=np.tile(face_n[:, c], 3), minlength=len(v))
                        for c in range(3)], axis=1)  # fmt: skip
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def joint_evidence(mesh: SkinnedMesh, vertices: np.ndarray, rendered: np.ndarray, residual: np.ndarray,
                   intrinsics: Intrinsics) -> JointEvidence:  # fmt: skip
    """What the sensor shows of each joint's parts in the posed mesh's vertices (V, 3).

    `rendered` and `residual` (H, W) are the best pose's depth and residual (DepthLikelihood
    .residual); `intrinsics` are the recording's, rescaled here when the image is smaller.
    """
    h, w = rendered.shape
    k = intrinsics if intrinsics.width == w else intrinsics.scaled(w / intrinsics.width)
    joint_masks, arm_masks = _vertex_masks(mesh)
    v = vertices.astype(np.float64)
    z = v[:, 2]
    view = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    facing = -(vertex_normals(v, mesh.faces) * view).sum(axis=1) > FACING_COS
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(k.fx * v[:, 0] / z + k.cx)
        r = np.rint(k.fy * v[:, 1] / z + k.cy)
    inside = facing & (z > 0) & (u >= 0) & (u < w) & (r >= 0) & (r < h)
    ui, ri = np.where(inside, u, 0).astype(int), np.where(inside, r, 0).astype(int)
    shown = rendered[ri, ui]
    visible = inside & (shown > 0) & (np.abs(shown - z) < VISIBLE_M)
    res = np.where(visible, residual[ri, ui], np.nan)  # clipped to +-T; +T where no subject is
    measured = np.isfinite(res)
    matched = measured & (np.abs(np.nan_to_num(res)) < MATCH_M)
    out = np.zeros((4, len(JOINT_NAMES)))
    out[2] = np.nan
    for j in range(len(JOINT_NAMES)):
        mine = inside & joint_masks[j]
        n = int(mine.sum())
        if n == 0:
            continue
        out[0, j], out[1, j] = (visible & mine).sum() / n, (matched & mine).sum() / n
        if (measured & mine).sum() >= MIN_MEASURED:
            out[2, j] = np.median(res[measured & mine])
    # Each patch of left-over pixels is blamed on the arm whose shoulder it comes nearest to,
    # relative to the arm's reach, if it comes within that reach.
    labels, n_patches = _unexplained_patches(residual)
    v_px, u_px = np.nonzero(labels)
    patch = labels[v_px, u_px] - 1
    gap, area = [], []
    for root_mask, arm_mask in arm_masks:
        root = v[root_mask].mean(axis=0)
        arm = v[arm_mask]
        reach = float(np.linalg.norm(arm - root, axis=1).max())
        scale = k.fx / root[2]  # pixels per metre at the shoulder
        d = np.hypot(u_px - (k.fx * root[0] / root[2] + k.cx), v_px - (k.fy * root[1] / root[2] + k.cy))
        closest = np.full(n_patches, np.inf)
        np.minimum.at(closest, patch, d / (reach * scale))
        gap.append(closest)
        area.append(reach * ARM_WIDTH_M * scale**2)
    gaps = np.array(gap).reshape(len(ARMS), n_patches)
    size = np.bincount(patch, minlength=n_patches)
    for a, (_, joints) in enumerate(ARMS.values()):
        mine = (np.argmin(gaps, axis=0) == a) & (gaps[a] < 1.0)
        out[3, [JOINT_NAMES.index(j) for j in joints]] = size[mine].sum() / area[a]
    return JointEvidence(*out)


_MASKS: dict[int, tuple[SkinnedMesh, tuple]] = {}  # by mesh identity; a few bodies at a time


def _vertex_masks(mesh: SkinnedMesh) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Per joint (16, V) which vertices its parts carry most, and per arm its root's and its
    whole reach's vertices: fixed for a mesh, so made once per mesh (every frame needs them)."""
    held = _MASKS.get(id(mesh))
    if held is not None and held[0] is mesh:
        return held[1]
    part = mesh.bone_indices[np.arange(mesh.n_vertices), np.argmax(mesh.bone_weights, axis=1)]
    joints = np.array([np.isin(part, [PARTS[p] for p in JOINT_PARTS[name]]) for name in JOINT_NAMES])
    arms = [(np.isin(part, [PARTS[p] for p in roots]),
             np.isin(part, [PARTS[p] for p in JOINT_PARTS[names[-1]] + roots]))
            for roots, names in ARMS.values()]  # fmt: skip
    if len(_MASKS) >= 8:
        _MASKS.clear()
    _MASKS[id(mesh)] = (mesh, (joints, arms))
    return joints, arms


def _unexplained_patches(residual: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected patches (labels (H, W), 0 = none; their count) of pixels the pose does not
    explain: off by the residual's clip value T (its largest magnitude) or more, as
    DepthLikelihood counts them (subject with no body, or body far behind or in front of what
    is measured), less the one-pixel fringe a silhouette leaves even when the pose is right."""
    t = np.nanmax(np.abs(residual)) if np.isfinite(residual).any() else 0.0
    off = (np.abs(np.nan_to_num(residual, nan=0.0)) >= t * 0.999) & (t > 0)
    core = cv2.erode(off.view(np.uint8), np.ones((2, 2), np.uint8))
    count, labels = cv2.connectedComponents(core, connectivity=8)
    return labels, count - 1


def confirmed_joints(outcomes: Sequence[DetectionOutcome]) -> np.ndarray:
    """(16,) bool: joints of parts that an accepted or already explained (pruned) detection
    confirms."""
    out = np.zeros(len(JOINT_NAMES), bool)
    for o in outcomes:
        if o.status in ("accepted", "pruned") and o.part in DETECTED_JOINTS:
            out[[JOINT_NAMES.index(j) for j in DETECTED_JOINTS[o.part]]] = True
    return out


def confidence_from(evidence: JointEvidence, confirmed: np.ndarray, lost: bool | np.ndarray) -> np.ndarray:
    """The calibrated map from evidence to confidence (docs/benchmarks.md, quality): enough of the
    joint's parts seen and matching, times no depth offset, raised by a confirmed detection.
    Elementwise, so (T, 16) evidence with (T, 1) `lost` gives a whole recording's."""
    seen = _ramp(evidence.seen, SEEN_LOW, SEEN_HIGH)
    level = 1.0 - _ramp(np.abs(np.nan_to_num(evidence.offset, nan=OFFSET_HIGH)), OFFSET_LOW, OFFSET_HIGH)
    whole = 1.0 - _ramp(evidence.missing, MISSING_LOW, MISSING_HIGH)
    conf = seen * level * whole
    conf = np.where(confirmed, np.maximum(conf, DETECTION_CONFIDENCE), conf)
    return conf * np.where(lost, LOST_FACTOR, 1.0)


def _ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 at or below lo, 1 at or above hi, linear between."""
    return np.clip((np.asarray(x, np.float64) - lo) / (hi - lo), 0.0, 1.0)


def joint_confidence(mesh: SkinnedMesh, vertices: np.ndarray, rendered: np.ndarray, residual: np.ndarray,
                     intrinsics: Intrinsics, outcomes: Sequence[DetectionOutcome],
                     lost: bool = False) -> np.ndarray:  # fmt: skip
    """(16,) confidence in 0..1 of each joint of the best pose, vocabulary order."""
    evidence = joint_evidence(mesh, vertices, rendered, residual, intrinsics)
    return confidence_from(evidence, confirmed_joints(outcomes), lost)
