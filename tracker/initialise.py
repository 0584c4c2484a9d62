"""Automatic start: find the person, guess the root pose, fit the body size.

Assumption (documented in the README): in the frame used, the person stands roughly upright,
facing the camera within about 45 degrees, with the arms below the shoulders. The floor, when
seen, gives "up" and the standing height; otherwise the camera's -y is taken as up.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.body import BODY_TO_CAMERA, BodyModel
from tracker.preprocess import Preprocessed
from tracker.shape import DEFAULT_HEIGHT_M

PELVIS_HEIGHT_RATIO = 0.53  # pelvis (hip centres) above the floor, as a share of stature
SURFACE_TO_AXIS_M = 0.08  # the visible front surface lies this far in front of the body axis


def up_vector(pre: Preprocessed) -> np.ndarray:
    """Unit "up" in camera coordinates: the floor normal if there is a floor, else -y."""
    if pre.floor_plane is not None:
        n = np.asarray(pre.floor_plane[:3], dtype=np.float64)
        n /= np.linalg.norm(n)
        return n if n[1] < 0 else -n
    return np.array([0.0, -1.0, 0.0])


def core_points(pre: Preprocessed) -> np.ndarray:
    """The subject's points near its median, so specks of wall or floor that segmentation let
    through cannot stretch the height or move the root: within 0.6 m across and in depth."""
    pts = pre.points.astype(np.float64)
    centre = np.median(pts, axis=0)
    near = (np.abs(pts[:, 0] - centre[0]) < 0.6) & (np.abs(pts[:, 2] - centre[2]) < 0.6)
    return pts[near] if near.sum() >= 20 else pts


def estimate_height(pre: Preprocessed) -> float:
    """Standing height of the subject from its points: top of head above the floor."""
    pts = core_points(pre)
    up = up_vector(pre)
    if pre.floor_plane is not None:
        plane = np.asarray(pre.floor_plane, dtype=np.float64)
        scale = np.linalg.norm(plane[:3])
        sign = 1.0 if plane[:3] @ up > 0 else -1.0
        heights = sign * (pts @ plane[:3] + plane[3]) / scale
        return float(np.percentile(heights, 99.5))
    h = pts @ up
    return float(np.percentile(h, 99.5) - np.percentile(h, 0.5))


def root_candidates(pre: Preprocessed, model: BodyModel, yaws_deg: tuple[float, ...]) -> list[np.ndarray]:
    """Standing states at the subject's position, upright along the floor normal, at each yaw."""
    pts = core_points(pre)
    up = up_vector(pre)
    centre = np.median(pts, axis=0)
    # Put the pelvis at hip height above the lowest points, on the body axis behind the surface.
    h_rel = (pts - centre) @ up
    foot = centre + up * np.percentile(h_rel, 0.5)
    pelvis = foot + up * PELVIS_HEIGHT_RATIO * model.shape.height
    view = pelvis / np.linalg.norm(pelvis)
    pelvis = pelvis + SURFACE_TO_AXIS_M * view
    align = _rotation_between(np.array([0.0, -1.0, 0.0]), up)
    out = []
    for yaw in yaws_deg:
        state = model.standing_state(position=pelvis)
        target = align @ BODY_TO_CAMERA @ Rotation.from_euler("y", np.radians(yaw)).as_matrix()
        y, x, z = Rotation.from_matrix(BODY_TO_CAMERA.T @ target).as_euler("YXZ")
        state[3:6] = (y, x, z)
        out.append(state)
    return out


def height_scale(pre: Preprocessed) -> float:
    """Body scale factor from the measured height, limited to plausible adults and children."""
    return float(np.clip(estimate_height(pre) / DEFAULT_HEIGHT_M, 0.75, 1.2))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else -np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)
