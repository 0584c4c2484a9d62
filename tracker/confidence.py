"""Per-joint confidence in 0..1 from the evidence the tracker has for each joint.

A joint is as trustworthy as the depth pixels that pin down the body parts meeting at it. The
best pose is rendered anyway (FrameResult.rendered, .residual), so for each part we count its
front-facing mesh vertices that land in the image, how many of those the rendered image shows
(not hidden behind another part: an arm behind the torso is seen by nobody), and how many of
those sit on subject pixels whose measured depth agrees with the body. A part the sensor does
not see is held only by the motion prior, and its joints get a low score even when they happen
to be right. A head, hand or foot detection that association accepted or found already
explained confirms its part and raises the score of the joints it carries.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracker.association import DetectionOutcome
from tracker.body import PARTS
from tracker.recording import JOINT_NAMES, Intrinsics
from tracker.skin import SkinnedMesh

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

FACING_COS = 0.3  # vertices seen more obliquely than about 73 degrees are not counted
VISIBLE_M = 0.04  # rendered depth this near a vertex's depth: the vertex is what the pixel shows
MATCH_M = 0.06  # measured depth this near the rendered one: the data agree with the part
EVIDENCE_LOW, EVIDENCE_HIGH = 0.15, 0.55  # share of a joint's facing vertices seen and matched: 0 -> 1
DETECTION_CONFIDENCE = 0.85  # a confirmed detection vouches at least this much
LOST_FACTOR = 0.5  # frames the tracker counts as lost keep half their score


@dataclass(frozen=True)
class PartEvidence:
    """Vertex counts per body part (B,): facing the camera inside the image; of those, shown in
    the rendered image; of those, on subject pixels that agree with the rendered depth."""

    facing: np.ndarray
    visible: np.ndarray
    matched: np.ndarray


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit outward normals of a posed mesh, area-weighted over the adjacent faces."""
    v = vertices.astype(np.float64)
    face_n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def part_evidence(mesh: SkinnedMesh, vertices: np.ndarray, rendered: np.ndarray, residual: np.ndarray,
                  intrinsics: Intrinsics) -> PartEvidence:  # fmt: skip
    """Count, per part, the posed vertices (V, 3) the sensor could see and those it does see.

    `rendered` and `residual` (H, W) are the best pose's depth and residual (DepthLikelihood
    .residual); `intrinsics` are the recording's, rescaled here when the image is smaller.
    """
    h, w = rendered.shape
    k = intrinsics if intrinsics.width == w else intrinsics.scaled(w / intrinsics.width)
    part = mesh.bone_indices[np.arange(mesh.n_vertices), np.argmax(mesh.bone_weights, axis=1)]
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
    res = residual[ri, ui]
    matched = visible & np.isfinite(res) & (np.abs(np.nan_to_num(res, nan=1.0)) < MATCH_M)
    n = len(PARTS)
    return PartEvidence(*(np.bincount(part[m], minlength=n) for m in (inside, visible, matched)))


def joint_shares(evidence: PartEvidence) -> tuple[np.ndarray, np.ndarray]:
    """Per joint (16,): the share of its parts' facing vertices that are visible, and the share
    that are visible and matched; 0 where none faces the camera."""
    vis, seen = np.zeros(len(JOINT_NAMES)), np.zeros(len(JOINT_NAMES))
    for j, name in enumerate(JOINT_NAMES):
        parts = [PARTS[p] for p in JOINT_PARTS[name]]
        facing = float(evidence.facing[parts].sum())
        if facing > 0:
            vis[j] = evidence.visible[parts].sum() / facing
            seen[j] = evidence.matched[parts].sum() / facing
    return vis, seen


def confirmed_joints(outcomes: Sequence[DetectionOutcome]) -> np.ndarray:
    """(16,) bool: joints of parts that an accepted or already explained (pruned) detection
    confirms."""
    out = np.zeros(len(JOINT_NAMES), bool)
    for o in outcomes:
        if o.status in ("accepted", "pruned") and o.part in DETECTED_JOINTS:
            out[[JOINT_NAMES.index(j) for j in DETECTED_JOINTS[o.part]]] = True
    return out


def confidence_from(seen: np.ndarray, confirmed: np.ndarray, lost: bool) -> np.ndarray:
    """The calibrated map from evidence to confidence (see README, Tracking quality)."""
    conf = np.clip((seen - EVIDENCE_LOW) / (EVIDENCE_HIGH - EVIDENCE_LOW), 0.0, 1.0)
    conf = np.where(confirmed, np.maximum(conf, DETECTION_CONFIDENCE), conf)
    return conf * (LOST_FACTOR if lost else 1.0)


def joint_confidence(mesh: SkinnedMesh, vertices: np.ndarray, rendered: np.ndarray, residual: np.ndarray,
                     intrinsics: Intrinsics, outcomes: Sequence[DetectionOutcome],
                     lost: bool = False) -> np.ndarray:  # fmt: skip
    """(16,) confidence in 0..1 of each joint of the best pose, vocabulary order."""
    _, seen = joint_shares(part_evidence(mesh, vertices, rendered, residual, intrinsics))
    return confidence_from(seen, confirmed_joints(outcomes), lost)
