"""Automatic start: find the person, guess the root pose, fit the body size.

Assumption (documented in docs/design.md): in the frame used, the person stands roughly upright or
crouches, facing the camera within about 45 degrees. The floor, when seen, gives "up" and the
height; otherwise the camera's -y is taken as up. Raised arms do not count towards the height.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.evidence.propagate import anchors
from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.shape import DEFAULT_HEIGHT_M
from tracker.model.skeleton import BODY_TO_CAMERA, dof_index
from tracker.observe.detect import Detection
from tracker.observe.preprocess import Preprocessed, up_from_floor
from tracker.search.solver import PointTarget

PELVIS_HEIGHT_RATIO = 0.53  # pelvis (hip centres) above the floor, as a share of stature
SURFACE_TO_AXIS_M = 0.08  # the visible front surface lies this far in front of the body axis
CENTRAL_HALF_WIDTH_M = 0.13  # the head lies within this of the body's centre line; raised hands not
CROUCH_HEIGHT_RATIO = 0.76  # top of the head of someone crouching, as a share of their stature
# A crouch (hips and knees bent, trunk leaning forward): the second kind of start pose.
CROUCH_POSE = {"root.pitch": -0.3, "lumbar.rx": 0.6, "thorax.rx": 0.2, "l_hip.rx": -0.6,
               "r_hip.rx": -0.6, "l_knee.flex": 1.6, "r_knee.flex": 1.6, "l_ankle.flex": -0.55,
               "r_ankle.flex": -0.55}


def up_vector(pre: Preprocessed) -> np.ndarray:
    """Unit "up" in camera coordinates: the floor normal if there is a floor, else -y."""
    return up_from_floor(pre.floor_plane)


def core_points(pre: Preprocessed) -> np.ndarray:
    """The subject's points near its median, so specks of wall or floor that segmentation let
    through cannot stretch the height or move the root: within 0.6 m across and in depth."""
    pts = pre.points.astype(np.float64)
    centre = np.median(pts, axis=0)
    near = (np.abs(pts[:, 0] - centre[0]) < 0.6) & (np.abs(pts[:, 2] - centre[2]) < 0.6)
    return pts[near] if near.sum() >= 20 else pts


def central_points(pts: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The points near the body's vertical centre line as the camera sees it: the head is
    among them, hands raised to the sides are not."""
    centre = np.median(pts, axis=0)
    right = np.cross(up, centre / np.linalg.norm(centre))
    right /= max(float(np.linalg.norm(right)), 1e-9)
    central = np.abs((pts - centre) @ right) < CENTRAL_HALF_WIDTH_M
    return pts[central] if central.sum() >= 20 else pts


def estimate_height(pre: Preprocessed) -> float:
    """Height of the subject from its points: top of head above the floor (hands raised above
    the head left out)."""
    up = up_vector(pre)
    pts = central_points(core_points(pre), up)
    if pre.floor_plane is not None:
        plane = np.asarray(pre.floor_plane, dtype=np.float64)
        scale = np.linalg.norm(plane[:3])
        sign = 1.0 if plane[:3] @ up > 0 else -1.0
        heights = sign * (pts @ plane[:3] + plane[3]) / scale
        return float(np.percentile(heights, 99.5))
    h = pts @ up
    return float(np.percentile(h, 99.5) - np.percentile(h, 0.5))


def root_candidates(pre: Preprocessed, model: BodyModel, yaws_deg: tuple[float, ...],
                    crouching: bool = False) -> list[np.ndarray]:
    """Standing (or crouching) states at the subject's position, upright along the floor normal,
    at each yaw."""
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
        if crouching:
            state = _crouched(model, state, foot, up)
        out.append(state)
    return out


def _crouched(model: BodyModel, standing: np.ndarray, foot: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The standing state bent into CROUCH_POSE, lowered so its ankles are at ankle height above
    the subject's lowest points."""
    state = standing.copy()
    for name, value in CROUCH_POSE.items():
        state[dof_index(name)] += value
    ankles = model.joints(state[None])[0][[JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("right_ankle")]]
    lowest = float(np.min((ankles - foot) @ up))
    state[:3] = state[:3] + up * (model.shape.ankle_height - lowest)
    return state


def height_scale(pre: Preprocessed, crouching: bool = False) -> float:
    """Body scale factor from the measured height (of someone standing, or crouching), limited
    to plausible adults and children."""
    stature = estimate_height(pre) / (CROUCH_HEIGHT_RATIO if crouching else 1.0)
    return float(np.clip(stature / DEFAULT_HEIGHT_M, 0.75, 1.2))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-9:
        return np.eye(3) if c > 0 else -np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def start_targets(model: BodyModel, state: np.ndarray, detections: list[Detection],
                  sigma_m: float) -> tuple[PointTarget, ...]:
    """The start's detections as the solver's point targets for a candidate `state`: the best head
    on the head, hands and feet on the side of the body they are on in that candidate (the more
    leftward of two on the left), each anchor's point pulled to where it would be seen there.

    A standing start's arms hang down; a raised arm's points then pull the trunk and head towards
    them instead (a start on the bundled jumps put the head 30 cm off); its hand detection pulls
    the arm up first."""
    by_label = anchors(model)
    world = model.world_transforms(state[None])[0]
    left = world[0, :3, 0]  # the body's left, camera frame
    pelvis = world[0, :3, 3]
    out = []
    for label in ("head", "hand", "foot"):
        found = sorted((d for d in detections if d.label == label), key=lambda d: -d.score)
        if label == "head":
            pairs = list(zip(found[:1], by_label["head"], strict=False))
        else:
            two = sorted(found[:2], key=lambda d: -float((np.asarray(d.position) - pelvis) @ left))
            side = {a.name[0]: a for a in by_label[label]}  # "l", "r"
            if len(two) == 2:
                pairs = [(two[0], side["l"]), (two[1], side["r"])]
            else:
                pairs = [(d, side["l" if (np.asarray(d.position) - pelvis) @ left > 0 else "r"]) for d in two]
        for det, anchor in pairs:
            seen = np.asarray(det.position, np.float64)
            target = seen * (1.0 + anchor.surface_m / float(np.linalg.norm(seen)))
            out.append(PointTarget(anchor.part, anchor.rest, target, sigma_m))
    return tuple(out)
