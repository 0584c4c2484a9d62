"""Canonical whole-limb poses: tried before each climb, and climbed from at a start.

Local moves cannot lift an arm out of the torso it has sunk into or swing it up to where a
fast reach has taken it; trying a few whole-limb poses each frame can. Those tried every frame
(`LIMB_LIBRARY`) are plain ones set by hand: arm down, forward, sideways or up, straight or
bent; thigh back, down, forward or raised, knee straight or bent.

An automatic start knows nothing of the pose, so after its climbs it climbs each limb again
from every pose of a wider set (`RESTART_LIBRARY`) and keeps the best if it gains. There an
arm's poses are chosen to cover where it can be: from a grid over every degree of freedom of
the shoulder and elbow inside the joint limits, farthest-point sampling on the elbow's and
wrist's positions relative to the shoulder, starting from the arm hanging down, so every
reachable arm lies within a known distance of one of them. Tried every frame, or in the
start's climbs in place of the plain ones, the wide set made the walks worse: a thin limb a
few pixels off costs twice (its own pixels on background, the subject's left unexplained), so
an odd pose that hides the arm behind the body or points it at the camera can outscore one
near the truth, and a climb is committed to the first big gain it takes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.skeleton import DOF_NAMES, LOWER, UPPER

Objective = Callable[[np.ndarray], np.ndarray]
# Per limb: (degrees of freedom, K x len(dofs) values).
Library = list[tuple[list[int], np.ndarray]]

ARM_POSES = 32  # per arm: within 0.37 m (elbow and wrist together) of every reachable arm


def arm_joints(side: str) -> list[int]:
    """Indices of the shoulder, elbow and wrist joints of side "l" or "r"."""
    name = "left" if side == "l" else "right"
    return [list(JOINT_NAMES).index(f"{name}_{j}") for j in ("shoulder", "elbow", "wrist")]


def leg_joints(side: str) -> list[int]:
    """Indices of the hip, knee and ankle joints of side "l" or "r"."""
    name = "left" if side == "l" else "right"
    return [list(JOINT_NAMES).index(f"{name}_{j}") for j in ("hip", "knee", "ankle")]


def arm_grid(side: str) -> tuple[list[int], list[int]]:
    """(every degree of freedom of shoulder and elbow, grid points for each)."""
    dofs = [f"{side}_shoulder.rx", f"{side}_shoulder.ry", f"{side}_shoulder.rz",
            f"{side}_elbow.flex", f"{side}_elbow.twist"]  # fmt: skip
    return [DOF_NAMES.index(d) for d in dofs], [9, 7, 9, 4, 3]


def leg_grid(side: str) -> tuple[list[int], list[int]]:
    """(every degree of freedom of hip and knee, grid points for each)."""
    dofs = [f"{side}_hip.rx", f"{side}_hip.ry", f"{side}_hip.rz", f"{side}_knee.flex"]
    return [DOF_NAMES.index(d) for d in dofs], [9, 5, 7, 5]


def grid_poses(dofs: list[int], points: list[int]) -> np.ndarray:
    """Every combination of `points[i]` values of each of `dofs` across its limits -> G x len(dofs).

    Shoulder and hip rotation vectors longer than pi are left out: they repeat shorter ones
    turned the other way, in contorted corners of the limits.
    """
    axes = [np.linspace(LOWER[d], UPPER[d], n) for d, n in zip(dofs, points, strict=True)]
    values = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(dofs))
    return values[np.linalg.norm(values[:, :3], axis=1) <= np.pi]


def _plain_arm(side: str, sign: float) -> tuple[list[int], np.ndarray]:
    dofs = [DOF_NAMES.index(f"{side}_{d}") for d in ("shoulder.rx", "shoulder.rz", "elbow.flex")]
    poses = [(rx, sign * rz, elbow) for rz in (-0.6, 0.3, 1.2, 2.1) for rx in (0.0, -1.1, -2.0)
             for elbow in (0.1, 1.5)]  # fmt: skip
    return dofs, np.array(poses)


def _plain_leg(side: str, sign: float) -> tuple[list[int], np.ndarray]:
    dofs = [DOF_NAMES.index(f"{side}_{d}") for d in ("hip.rx", "hip.rz", "knee.flex")]
    poses = [(rx, sign * rz, knee) for rx in (0.4, 0.0, -0.7, -1.4) for rz in (0.0, 0.4)
             for knee in (0.1, 1.3)]  # fmt: skip
    return dofs, np.array(poses)


def spread_poses(dofs: list[int], points: list[int], joints: list[int], count: int,
                 model: BodyModel | None = None) -> np.ndarray:  # fmt: skip
    """`count` x len(dofs) values of `dofs` spread over where the middle and end joints can be,
    chosen from `grid_poses(dofs, points)`."""
    model = model or BodyModel()
    values = grid_poses(dofs, points)
    # Least turned first, so that of poses placing the joints alike (a straight arm at any
    # twist) the sampling keeps the plainest.
    values = values[np.argsort(np.abs(values).sum(axis=1), kind="stable")]
    rest = model.standing_state()
    states = np.repeat(rest[None], len(values), axis=0)
    states[:, dofs] = values
    at = model.joints(states)
    root, middle, end = (at[:, j] for j in joints)
    features = np.hstack([middle - root, end - root])
    standing = model.joints(rest[None])[0]
    hanging = (standing[joints[1:]] - standing[joints[0]]).ravel()
    chosen = [int(np.argmin(np.linalg.norm(features - hanging, axis=1)))]
    distance = np.linalg.norm(features - features[chosen[0]], axis=1)
    while len(chosen) < count:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(features - features[chosen[-1]], axis=1))
    return values[chosen]


SIDES = (("l", 1.0), ("r", -1.0))
LIMB_LIBRARY: Library = [limb for side, sign in SIDES
                         for limb in (_plain_arm(side, sign), _plain_leg(side, sign))]  # fmt: skip


def _restart_library() -> Library:
    model = BodyModel()
    library = []
    for side, sign in SIDES:
        dofs, points = arm_grid(side)
        library += [(dofs, spread_poses(dofs, points, arm_joints(side), ARM_POSES, model)),
                    _plain_leg(side, sign)]  # fmt: skip
    return library


RESTART_LIBRARY = _restart_library()
# The joints along each limb of RESTART_LIBRARY, root first: where its poses put the limb.
RESTART_JOINTS = [chain(side) for side, _ in SIDES for chain in (arm_joints, leg_joints)]


def with_limb_poses(state: np.ndarray, dofs: list[int], poses: np.ndarray) -> np.ndarray:
    """`state` with one limb's `dofs` set to each of `poses` -> K x D, inside the limits."""
    out = np.repeat(state[None], len(poses), axis=0)
    out[:, dofs] = poses
    return np.clip(out, LOWER, UPPER)


def try_limb_poses(objective: Objective, state: np.ndarray, score: float,
                   library: Library) -> tuple[np.ndarray, float]:
    """Swap in canonical limb poses of `library` (all limbs' in one batch), keep each limb's best
    if it beats the current pose, and check the combination."""
    cands, owner = [], []
    for k, (dofs, poses) in enumerate(library):
        cands.append(with_limb_poses(state, dofs, poses))
        owner += [k] * len(poses)
    all_c = np.concatenate(cands)
    s = objective(all_c)
    owner_arr = np.array(owner)
    combined, best, best_score, gains = state.copy(), state, score, 0
    for k, (dofs, _) in enumerate(library):
        rows = np.flatnonzero(owner_arr == k)
        j = rows[int(np.argmax(s[rows]))]
        if s[j] > score:
            combined[dofs] = all_c[j, dofs]
            gains += 1
            if s[j] > best_score:
                best, best_score = all_c[j], float(s[j])
    if gains > 1:
        c = float(objective(combined[None])[0])
        if c > best_score:
            best, best_score = combined, c
    return best.copy(), best_score

