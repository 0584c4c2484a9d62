"""The kinematic chain: parts, degrees of freedom, joint limits, forward kinematics.

The body frame of the rest pose has x to the subject's left, y up and z forward, with the
origin at the pelvis (midpoint of the hip joints). In the rest pose the arms hang 45 degrees
below horizontal, legs straight; every part's frame sits at its joint with axes parallel to
the body frame, so a part's local transform is X^i = T(offset_i) R_i(theta) and its world
transform W^i = X^1 ... X^parent(i) X^i (the root's also carries the camera placement).

State vector (45 numbers): root translation in the camera frame (metres), root yaw/pitch/roll
(radians, about the body's up, left and forward axes, relative to standing upright facing a
level camera), then per joint either a rotation vector in the part frame (3-DOF ball joints:
spine, neck, shoulders, hips) or angles about fixed axes (clavicles, elbows, wrists, knees,
ankles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.model.shape import BodyShape

PART_NAMES: tuple[str, ...] = (
    "pelvis",
    "abdomen",
    "chest",
    "head",
    "l_clavicle",
    "l_upper_arm",
    "l_forearm",
    "l_hand",
    "r_clavicle",
    "r_upper_arm",
    "r_forearm",
    "r_hand",
    "l_thigh",
    "l_shin",
    "l_foot",
    "r_thigh",
    "r_shin",
    "r_foot",
)
PARTS = {name: i for i, name in enumerate(PART_NAMES)}
PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 2, 4, 5, 6, 2, 8, 9, 10, 0, 12, 13, 0, 15, 16)


ARM_REST_ANGLE = np.deg2rad(45.0)  # below horizontal, in the rest pose
# Body frame (x left, y up, z forward) -> camera frame (x right, y down, z forward) for a
# subject standing upright facing a level camera.
BODY_TO_CAMERA = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Dof:
    """One degree of freedom: what it moves, how, and how far it may go."""

    name: str
    part: int
    kind: str  # "t" translation, "euler" root angle, "rotvec" ball-joint component, "axis"
    axis: tuple[float, float, float]
    lower: float
    upper: float


def _arm_dir(side: float) -> np.ndarray:
    return np.array([side * np.cos(ARM_REST_ANGLE), -np.sin(ARM_REST_ANGLE), 0.0])


def _elbow_axis(side: float) -> tuple[float, float, float]:
    """Hinge axis of elbow and wrist: flexing by a positive angle brings the forearm forward."""
    axis = np.cross(_arm_dir(side), [0.0, 0.0, 1.0])
    return tuple(float(a) for a in axis / np.linalg.norm(axis))


def _ball(prefix: str, part: str, x: tuple, y: tuple, z: tuple) -> list[Dof]:
    p = PARTS[part]
    return [
        Dof(f"{prefix}.rx", p, "rotvec", (1.0, 0.0, 0.0), *x),
        Dof(f"{prefix}.ry", p, "rotvec", (0.0, 1.0, 0.0), *y),
        Dof(f"{prefix}.rz", p, "rotvec", (0.0, 0.0, 1.0), *z),
    ]


def _mirror(lo_hi: tuple[float, float]) -> tuple[float, float]:
    """Limits of a rotation about y or z for the right side: mirroring x flips their sign."""
    return (-lo_hi[1], -lo_hi[0])


def _side_dofs(s: str, sign: float) -> list[Dof]:
    """Degrees of freedom of one arm and leg; `sign` is +1 for left, -1 for right."""

    def m(lo_hi: tuple[float, float]) -> tuple[float, float]:
        return lo_hi if sign > 0 else _mirror(lo_hi)

    flex = _elbow_axis(sign)
    arm = tuple(float(a) for a in _arm_dir(sign))
    return [
        Dof(f"{s}_clavicle.elevate", PARTS[f"{s}_clavicle"], "axis", (0.0, 0.0, sign), -0.3, 0.5),
        Dof(f"{s}_clavicle.protract", PARTS[f"{s}_clavicle"], "axis", (0.0, -sign, 0.0), -0.3, 0.4),
        *_ball(f"{s}_shoulder", f"{s}_upper_arm", (-2.8, 1.2), m((-1.6, 1.0)), m((-1.0, 2.6))),
        Dof(f"{s}_elbow.flex", PARTS[f"{s}_forearm"], "axis", flex, -0.05, 2.6),
        Dof(f"{s}_elbow.twist", PARTS[f"{s}_forearm"], "axis", arm, -1.4, 1.4),
        Dof(f"{s}_wrist.flex", PARTS[f"{s}_hand"], "axis", flex, -1.2, 1.2),
        Dof(f"{s}_wrist.deviate", PARTS[f"{s}_hand"], "axis", (0.0, 0.0, 1.0), -0.6, 0.6),
    ]


def _leg_dofs(s: str, sign: float) -> list[Dof]:
    def m(lo_hi: tuple[float, float]) -> tuple[float, float]:
        return lo_hi if sign > 0 else _mirror(lo_hi)

    return [
        *_ball(f"{s}_hip", f"{s}_thigh", (-2.2, 0.6), m((-0.8, 0.8)), m((-0.5, 1.2))),
        Dof(f"{s}_knee.flex", PARTS[f"{s}_shin"], "axis", (1.0, 0.0, 0.0), -0.05, 2.6),
        Dof(f"{s}_ankle.flex", PARTS[f"{s}_foot"], "axis", (1.0, 0.0, 0.0), -0.6, 0.9),
        Dof(f"{s}_ankle.roll", PARTS[f"{s}_foot"], "axis", (0.0, 0.0, sign), -0.5, 0.5),
    ]


def _build_dofs() -> tuple[Dof, ...]:
    root = PARTS["pelvis"]
    dofs = [
        Dof("root.x", root, "t", (1.0, 0.0, 0.0), -6.0, 6.0),
        Dof("root.y", root, "t", (0.0, 1.0, 0.0), -6.0, 6.0),
        Dof("root.z", root, "t", (0.0, 0.0, 1.0), 0.3, 9.0),
        Dof("root.yaw", root, "euler", (0.0, 1.0, 0.0), -np.inf, np.inf),
        Dof("root.pitch", root, "euler", (1.0, 0.0, 0.0), -1.5, 1.5),
        Dof("root.roll", root, "euler", (0.0, 0.0, 1.0), -1.5, 1.5),
        *_ball("lumbar", "abdomen", (-0.5, 0.9), (-0.6, 0.6), (-0.5, 0.5)),
        *_ball("thorax", "chest", (-0.4, 0.6), (-0.6, 0.6), (-0.4, 0.4)),
        *_ball("neck", "head", (-0.8, 0.9), (-1.3, 1.3), (-0.7, 0.7)),
        *_side_dofs("l", 1.0),
        *_side_dofs("r", -1.0),
        *_leg_dofs("l", 1.0),
        *_leg_dofs("r", -1.0),
    ]
    return tuple(dofs)


DOFS: tuple[Dof, ...] = _build_dofs()
DOF_NAMES: tuple[str, ...] = tuple(d.name for d in DOFS)
N_DOF = len(DOFS)
LOWER = np.array([d.lower for d in DOFS])
UPPER = np.array([d.upper for d in DOFS])
TRUNK_PARTS = frozenset({PARTS["pelvis"], PARTS["abdomen"], PARTS["chest"]})


@dataclass(frozen=True, eq=False)
class Chain:
    """A kinematic chain as the search sees it: parts with their parents, the freedoms that move
    them with their limits, and which parts form the trunk (the rest hang off it in branches).

    The search takes one of these rather than the body's module constants, so it runs on any
    chain (tests use a toy one). Parents come before their children.
    """

    part_names: tuple[str, ...]
    parents: tuple[int, ...]
    dofs: tuple[Dof, ...]
    trunk: frozenset[int]

    @property
    def n_dof(self) -> int:
        return len(self.dofs)

    @property
    def lower(self) -> np.ndarray:
        return np.array([d.lower for d in self.dofs])

    @property
    def upper(self) -> np.ndarray:
        return np.array([d.upper for d in self.dofs])

    def descendants(self, part: int) -> frozenset[int]:
        """The part and every part below it: what moves when its joint turns."""
        out = {part}
        for b, parent in enumerate(self.parents):
            if parent in out:
                out.add(b)
        return frozenset(out)

    def branch_of(self, part: int) -> str:
        """The branch (limb) a part hangs in, named by its first part off the trunk; "trunk"
        for the trunk's own parts."""
        if part in self.trunk:
            return "trunk"
        while self.parents[part] not in self.trunk:
            part = self.parents[part]
        return self.part_names[part]


BODY_CHAIN = Chain(PART_NAMES, PARENTS, DOFS, TRUNK_PARTS)
descendants = BODY_CHAIN.descendants  # the body's parts below a part, for its many users


def _factor_structure() -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """How states become rotation factors: (D, 3F) map from states to F rotation vectors, and
    per slot j the parts with a j-th factor and that factor's index (applied in order)."""
    factors: list[tuple[int, np.ndarray]] = []  # (part, D x 3 block of the map)
    i = 3
    while i < len(DOFS):
        dof = DOFS[i]
        block = np.zeros((len(DOFS), 3))
        if dof.kind == "rotvec":
            block[i : i + 3] = np.eye(3)
            i += 3
        else:
            block[i] = dof.axis
            i += 1
        factors.append((dof.part, block))
    per_part: dict[int, list[int]] = {}
    for f, (part, _) in enumerate(factors):
        per_part.setdefault(part, []).append(f)
    if sorted(per_part) != list(range(len(PART_NAMES))):
        raise AssertionError("every part needs a rotation factor")
    slots = []
    for j in range(max(len(v) for v in per_part.values())):
        parts = sorted(p for p, v in per_part.items() if len(v) > j)
        slots.append((np.array(parts), np.array([per_part[p][j] for p in parts])))
    return np.concatenate([b for _, b in factors], axis=1), slots


def _levels() -> list[tuple[np.ndarray, np.ndarray]]:
    """Non-root parts grouped by depth in the chain, with their parents."""
    depth = [0] * len(PARENTS)
    for b, parent in enumerate(PARENTS):
        if parent >= 0:
            depth[b] = depth[parent] + 1
    levels = []
    for d in range(1, max(depth) + 1):
        parts = np.array([b for b in range(len(PARENTS)) if depth[b] == d])
        levels.append((parts, np.array(PARENTS)[parts]))
    return levels


FACTOR_MAP, FACTOR_SLOTS = _factor_structure()
LEVELS = _levels()


def dof_index(name: str) -> int:
    """Position of a named degree of freedom in the state vector."""
    try:
        return DOF_NAMES.index(name)
    except ValueError:
        raise KeyError(f"no degree of freedom named {name!r}") from None


def clamp_to_limits(states: np.ndarray) -> np.ndarray:
    """States with every degree of freedom pushed inside its anatomical range."""
    return np.clip(states, LOWER, UPPER)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, vectorised: ... x 3 rotation vectors -> ... x 3 x 3 matrices.

    Written as cos(t) I + sin(t)/t [v]x + (1 - cos(t))/t^2 v v^T, entry by entry: the search
    turns thousands of small batches per frame, where each numpy call's overhead counts more
    than its arithmetic.
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta2 = np.einsum("...i,...i->...", rotvec, rotvec)
    theta = np.sqrt(theta2)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    out = rotvec[..., :, None] * (b[..., None] * rotvec)[..., None, :]
    diag = 1.0 - b * theta2
    ax = a[..., None] * rotvec
    x, y, z = ax[..., 0], ax[..., 1], ax[..., 2]
    out[..., 0, 0] += diag
    out[..., 1, 1] += diag
    out[..., 2, 2] += diag
    out[..., 0, 1] -= z
    out[..., 0, 2] += y
    out[..., 1, 2] -= x
    out[..., 1, 0] += z
    out[..., 2, 0] -= y
    out[..., 2, 1] += x
    return out


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Inverse of rotvec_to_matrix (angles in [0, pi])."""
    from scipy.spatial.transform import Rotation

    flat = matrix.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(matrix.shape[:-2] + (3,))


@dataclass(frozen=True)
class Skeleton:
    """Rest-pose joint positions of one body shape (body frame, metres)."""

    joint_origins: np.ndarray  # B x 3: where each part's joint sits in the rest pose
    landmarks: dict[str, tuple[int, np.ndarray]]  # contract joint -> (part, rest position)
    ends: dict[str, np.ndarray]  # rest positions of segment ends (fingertips, toes, crown)


def build_skeleton(shape: BodyShape) -> Skeleton:
    """Place every joint of the rest pose from the body measurements."""
    s = shape
    origins = np.zeros((len(PART_NAMES), 3))
    lumbar = np.array([0.0, s.lumbar_height, -0.01])
    thoracic = lumbar + [0.0, s.spine_lower, 0.0]
    c7 = thoracic + [0.0, s.spine_upper, -0.01]
    skull_base = c7 + [0.0, s.neck_length, 0.015]
    head_center = skull_base + [0.0, s.head_center_height, 0.01]
    origins[PARTS["abdomen"]] = lumbar
    origins[PARTS["chest"]] = thoracic
    origins[PARTS["head"]] = c7
    ends: dict[str, np.ndarray] = {"crown": head_center + [0.0, 0.12 * s.height / 1.75, 0.0]}
    landmarks: dict[str, tuple[int, np.ndarray]] = {
        "head": (PARTS["head"], head_center),
        "neck": (PARTS["head"], skull_base),
        "chest": (PARTS["chest"], thoracic + [0.0, 0.45 * s.spine_upper, 0.0]),
        "pelvis": (PARTS["pelvis"], np.zeros(3)),
    }
    for side, sign in (("l", 1.0), ("r", -1.0)):
        word = "left" if sign > 0 else "right"
        sternoclavicular = c7 + [sign * 0.025, -0.045, 0.05]
        shoulder = np.array([sign * s.shoulder_width / 2, c7[1] - 0.035, c7[2] - 0.005])
        arm = _arm_dir(sign)
        elbow = shoulder + s.upper_arm * arm
        wrist = elbow + s.forearm * arm
        hip = np.array([sign * s.hip_width / 2, 0.0, 0.0])
        knee = hip + [0.0, -s.thigh, 0.0]
        ankle = knee + [0.0, -s.shin, 0.0]
        origins[PARTS[f"{side}_clavicle"]] = sternoclavicular
        origins[PARTS[f"{side}_upper_arm"]] = shoulder
        origins[PARTS[f"{side}_forearm"]] = elbow
        origins[PARTS[f"{side}_hand"]] = wrist
        origins[PARTS[f"{side}_thigh"]] = hip
        origins[PARTS[f"{side}_shin"]] = knee
        origins[PARTS[f"{side}_foot"]] = ankle
        ends[f"{side}_fingertip"] = wrist + s.hand * arm
        ends[f"{side}_toe"] = ankle + [0.0, -s.ankle_height + 0.02, 0.72 * s.foot_length]
        ends[f"{side}_heel"] = ankle + [0.0, -s.ankle_height + 0.03, -0.22 * s.foot_length]
        for joint, part, pos in (
            ("shoulder", "upper_arm", shoulder),
            ("elbow", "forearm", elbow),
            ("wrist", "hand", wrist),
            ("hip", "thigh", hip),
            ("knee", "shin", knee),
            ("ankle", "foot", ankle),
        ):
            landmarks[f"{word}_{joint}"] = (PARTS[f"{side}_{part}"], pos)
    return Skeleton(origins, landmarks, ends)


_LEAF_ENDS = {"head": "crown", "l_hand": "l_fingertip", "r_hand": "r_fingertip",
              "l_foot": "l_toe", "r_foot": "r_toe"}  # fmt: skip


def bone_ends(skeleton: Skeleton) -> np.ndarray:
    """(B, 3) where each part's bone ends, relative to its joint, in the rest pose: the first
    child's joint (abdomen for the pelvis, head for the chest), or the crown, fingertip or toe."""
    origins = skeleton.joint_origins
    ends = np.empty_like(origins)
    for b, name in enumerate(PART_NAMES):
        ends[b] = skeleton.ends[_LEAF_ENDS[name]] if name in _LEAF_ENDS else origins[PARENTS.index(b)]
    return ends - origins
