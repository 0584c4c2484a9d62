"""Retargeting captured motion onto the body model by inverse kinematics on bone directions.

Clips come from skeletons with other proportions and other rest poses, so matching joint
positions would fight the bone lengths and copying joint rotations would need per-family
rest-pose corrections. Matching bone directions (plus a rescaled root path) is independent of
both: each frame solves a small bounded least-squares problem, warm-started from the last one,
so the result always lies inside the model's joint limits.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.skeleton import DOF_NAMES, LOWER, UPPER

# Bones whose directions the model must follow: (motion landmark a, b) -> (model point a, b).
# Model points are contract joints or the skeleton's segment ends.
BONES: tuple[tuple[str, str, str, str, float], ...] = (
    ("r_hip", "l_hip", "right_hip", "left_hip", 2.0),
    ("pelvis", "neck_base", "pelvis", "c7", 2.0),
    ("r_shoulder", "l_shoulder", "right_shoulder", "left_shoulder", 1.5),
    ("neck_base", "head_top", "c7", "crown", 1.0),
    ("l_shoulder", "l_elbow", "left_shoulder", "left_elbow", 1.0),
    ("l_elbow", "l_wrist", "left_elbow", "left_wrist", 1.0),
    ("l_wrist", "l_hand_end", "left_wrist", "l_fingertip", 0.3),
    ("r_shoulder", "r_elbow", "right_shoulder", "right_elbow", 1.0),
    ("r_elbow", "r_wrist", "right_elbow", "right_wrist", 1.0),
    ("r_wrist", "r_hand_end", "right_wrist", "r_fingertip", 0.3),
    ("l_hip", "l_knee", "left_hip", "left_knee", 1.0),
    ("l_knee", "l_ankle", "left_knee", "left_ankle", 1.0),
    ("l_ankle", "l_toe", "left_ankle", "l_toe", 0.5),
    ("r_hip", "r_knee", "right_hip", "right_knee", 1.0),
    ("r_knee", "r_ankle", "right_knee", "right_ankle", 1.0),
    ("r_ankle", "r_toe", "right_ankle", "r_toe", 0.5),
)
SMOOTHNESS = 0.05  # pull toward the previous frame: picks one answer where directions allow many
TWIST_PRIOR = 0.15  # pull twists that bone directions cannot see toward neutral
_TWISTS = [i for i, n in enumerate(DOF_NAMES) if n.endswith((".ry", ".twist")) and not n.startswith("root")]


class _ModelPoints:
    """Contract joints plus segment ends of a model, computed for batches of states."""

    def __init__(self, model: BodyModel) -> None:
        skel = model.skeleton
        from tracker.model.skeleton import PARTS

        extra = {
            "c7": (PARTS["head"], skel.joint_origins[PARTS["head"]]),
            "crown": (PARTS["head"], skel.ends["crown"]),
            "l_fingertip": (PARTS["l_hand"], skel.ends["l_fingertip"]),
            "r_fingertip": (PARTS["r_hand"], skel.ends["r_fingertip"]),
            "l_toe": (PARTS["l_foot"], skel.ends["l_toe"]),
            "r_toe": (PARTS["r_foot"], skel.ends["r_toe"]),
        }
        table = {**skel.landmarks, **extra}
        self.names = list(JOINT_NAMES) + list(extra)
        self.parts = np.array([table[n][0] for n in self.names])
        self.rest = np.array([table[n][1] for n in self.names])
        self.model = model

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return self.model.points_on_parts(states, self.parts, self.rest)

    def index(self, name: str) -> int:
        return self.names.index(name)


def retarget(
    model: BodyModel,
    landmark_names: list[str],
    positions: np.ndarray,
    root_scale: float,
) -> np.ndarray:
    """Motion landmarks (T x L x 3, camera frame, metres) -> T x D model states.

    `root_scale` multiplies the captured pelvis path about its first frame, so a smaller
    body takes proportionally smaller steps and its feet stay on the floor.
    """
    points = _ModelPoints(model)
    lm = {n: i for i, n in enumerate(landmark_names)}
    bones = [b for b in BONES if b[0] in lm and b[1] in lm]
    ia = np.array([lm[b[0]] for b in bones])
    ib = np.array([lm[b[1]] for b in bones])
    ja = np.array([points.index(b[2]) for b in bones])
    jb = np.array([points.index(b[3]) for b in bones])
    weights = np.array([b[4] for b in bones])[:, None]
    pelvis = positions[:, lm["pelvis"]]
    root_path = pelvis[0] + root_scale * (pelvis - pelvis[0])
    target_dir = positions[:, ib] - positions[:, ia]
    target_dir /= np.linalg.norm(target_dir, axis=-1, keepdims=True)
    i_pelvis = points.index("pelvis")

    def residuals(states: np.ndarray, t: int, prev: np.ndarray) -> np.ndarray:
        p = points(states)
        d = p[:, jb] - p[:, ja]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        r_dir = ((d - target_dir[t]) * weights).reshape(len(states), -1)
        r_root = 3.0 * (p[:, i_pelvis] - root_path[t])
        r_smooth = SMOOTHNESS * (states - prev)
        r_twist = TWIST_PRIOR * states[:, _TWISTS]
        return np.concatenate([r_dir, r_root, r_smooth, r_twist], axis=1)

    def jacobian(x: np.ndarray, t: int, prev: np.ndarray) -> np.ndarray:
        eps = 1e-5
        batch = np.repeat(x[None], len(x) + 1, axis=0)
        batch[1:] += np.eye(len(x)) * eps
        r = residuals(batch, t, prev)
        return ((r[1:] - r[0]) / eps).T

    lower, upper = LOWER.copy(), UPPER.copy()
    lower[:3], upper[:3] = -np.inf, np.inf
    state = _initial_state(model, positions[0], lm, root_path[0])
    out = np.empty((len(positions), len(DOF_NAMES)))
    for t in range(len(positions)):
        prev = state.copy()
        x0 = np.clip(state, lower + 1e-6, upper - 1e-6)
        sol = least_squares(
            lambda x, t=t, prev=prev: residuals(x[None], t, prev)[0],
            x0,
            jac=lambda x, t=t, prev=prev: jacobian(x, t, prev),
            bounds=(lower, upper),
            max_nfev=60 if t == 0 else 15,
            xtol=1e-6,
            ftol=1e-6,
        )
        state = sol.x
        out[t] = state
    return out


def _initial_state(
    model: BodyModel, first: np.ndarray, lm: dict[str, int], root: np.ndarray
) -> np.ndarray:
    """A standing pose at the first frame's pelvis, turned to the first frame's heading."""
    hips = first[lm["l_hip"]] - first[lm["r_hip"]]
    # Camera frame: a subject facing the camera has its left hip toward +x.
    yaw = float(np.arctan2(hips[2], hips[0]))
    return model.standing_state(position=root, yaw=yaw)
