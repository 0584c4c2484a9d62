"""Forward kinematics of one state with the world axis and pivot of every freedom, in numba.

A gradient-based solver needs, for a point x on part k, how x moves with each of the 45 degrees of
freedom: dx/dtheta_d = a_d x (x - p_d) for a rotation whose world axis is a_d through pivot p_d (the
part's joint), e_d for a root translation, zero for a freedom not on the chain from the root to k.
`pose_chain` poses the chain once and gives every (a_d, p_d); `point_velocity` turns them into the
Jacobian row of a point. A ball joint's three freedoms are the components of a rotation vector r:
d exp([r]) / dr_i = [J_l(r) e_i] exp([r]), so their world axes are the parent's rotation times the
columns of the left Jacobian J_l(r) of SO(3) (exact, not a small-angle approximation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from tracker.model.skeleton import BODY_TO_CAMERA, DOFS, PARENTS, PART_NAMES


@dataclass(frozen=True, eq=False)
class ChainTables:
    """The chain as flat arrays for the kernels: per part its parent, offset from the parent's
    joint and rest joint position; per rotation factor its part, first freedom, kind (0 a fixed
    axis, 1 a rotation vector) and axis; which freedoms move which part."""

    parents: np.ndarray  # (B,) int64
    offsets: np.ndarray  # (B, 3)
    origins: np.ndarray  # (B, 3)
    factor_start: np.ndarray  # (B,) first factor of each part
    factor_count: np.ndarray  # (B,)
    factor_dof: np.ndarray  # (F,)
    factor_kind: np.ndarray  # (F,)
    factor_axis: np.ndarray  # (F, 3)
    moves: np.ndarray  # (B, D) bool: freedom d moves part b
    body_to_camera: np.ndarray  # (3, 3)


def _factors() -> list[tuple[int, int, int, tuple[float, float, float]]]:
    """(part, first freedom, kind, axis) of every rotation factor, in the order they apply."""
    out = []
    i = 3
    while i < len(DOFS):
        dof = DOFS[i]
        if dof.kind == "rotvec":
            out.append((dof.part, i, 1, (0.0, 0.0, 0.0)))
            i += 3
        else:
            out.append((dof.part, i, 0, dof.axis))
            i += 1
    return sorted(out, key=lambda f: (f[0], f[1]))  # by part; within a part in state order


def chain_tables(joint_origins: np.ndarray) -> ChainTables:
    """The tables of the body chain for one skeleton's rest joint positions."""
    parents = np.array(PARENTS, dtype=np.int64)
    origins = np.asarray(joint_origins, dtype=np.float64)
    offsets = origins - np.where(parents[:, None] >= 0, origins[parents], 0.0)
    factors = _factors()
    n_parts = len(PART_NAMES)
    start = np.zeros(n_parts, dtype=np.int64)
    count = np.zeros(n_parts, dtype=np.int64)
    for f, (part, _, _, _) in enumerate(factors):
        if count[part] == 0:
            start[part] = f
        count[part] += 1
    moves = np.zeros((n_parts, len(DOFS)), dtype=np.bool_)
    for b in range(n_parts):
        chain, p = set(), b
        while p >= 0:
            chain.add(p)
            p = PARENTS[p]
        moves[b] = [dof.part in chain for dof in DOFS]
    return ChainTables(
        parents, offsets, origins, start, count,
        np.array([f[1] for f in factors], dtype=np.int64), np.array([f[2] for f in factors], dtype=np.int64),
        np.array([f[3] for f in factors], dtype=np.float64), moves, BODY_TO_CAMERA.astype(np.float64),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def _skew_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> matrix (3, 3)."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    t = np.sqrt(t2)
    if t < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(t) / t, (1.0 - np.cos(t)) / t2
    r = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r[i, j] = b * w[i] * w[j]
        r[i, i] += 1.0 - b * t2
    r[0, 1] -= a * w[2]
    r[0, 2] += a * w[1]
    r[1, 2] -= a * w[0]
    r[1, 0] += a * w[2]
    r[2, 0] -= a * w[1]
    r[2, 1] += a * w[0]
    return r


@numba.njit(cache=True, nogil=True)
def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """J_l(w) = I + (1 - cos t) / t^2 [w]x + (t - sin t) / t^3 [w]x^2."""
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    t = np.sqrt(t2)
    if t < 1e-6:
        a, b = 0.5, 1.0 / 6.0
    else:
        a, b = (1.0 - np.cos(t)) / t2, (t - np.sin(t)) / (t2 * t)
    k = np.zeros((3, 3))
    k[0, 1], k[0, 2], k[1, 2] = -w[2], w[1], -w[0]
    k[1, 0], k[2, 0], k[2, 1] = w[2], -w[1], w[0]
    return np.eye(3) + a * k + b * (k @ k)


@numba.njit(cache=True, nogil=True)
def pose_chain(state, parents, offsets, factor_start, factor_count, factor_dof, factor_kind,
               factor_axis, body_to_camera):  # fmt: skip
    """One state -> world rotations (B, 3, 3) and joint positions (B, 3) of every part, and the
    world axis (D, 3) and pivot (D, 3) of every freedom (a translation's axis is its direction)."""
    n_parts = len(parents)
    n_dof = len(state)
    rot = np.empty((n_parts, 3, 3))
    pos = np.empty((n_parts, 3))
    axes = np.zeros((n_dof, 3))
    pivots = np.zeros((n_dof, 3))
    for b in range(n_parts):
        p = parents[b]
        if p < 0:
            pre = body_to_camera.copy()
            t = state[0:3].copy()
            for i in range(3):
                axes[i, i] = 1.0
        else:
            pre = rot[p].copy()
            t = rot[p] @ offsets[b] + pos[p]
        for f in range(factor_start[b], factor_start[b] + factor_count[b]):
            d = factor_dof[f]
            if factor_kind[f] == 0:
                axes[d] = pre @ factor_axis[f]
                pivots[d] = t
                step = _skew_exp(factor_axis[f] * state[d])
            else:
                w = state[d : d + 3].copy()
                jl = pre @ _left_jacobian(w)
                for i in range(3):
                    axes[d + i] = jl[:, i]
                    pivots[d + i] = t
                step = _skew_exp(w)
            pre = pre @ step
        rot[b] = pre
        pos[b] = t
    return rot, pos, axes, pivots


@numba.njit(cache=True, inline="always")
def point_velocity(x, d, axes, pivots):
    """dx/dtheta_d (3,) of a point x rigidly carried by a part that freedom d moves."""
    a = axes[d]
    if d < 3:
        return a.copy()
    r = x - pivots[d]
    out = np.empty(3)
    out[0] = a[1] * r[2] - a[2] * r[1]
    out[1] = a[2] * r[0] - a[0] * r[2]
    out[2] = a[0] * r[1] - a[1] * r[0]
    return out


@numba.njit(cache=True, inline="always")
def posed_point(rest, part, rot, pos, origins):
    """A rest-pose point on `part` -> the camera frame."""
    return rot[part] @ (rest - origins[part]) + pos[part]


class PosedChain:
    """`pose_chain` of one state, with the tables it came from."""

    def __init__(self, tables: ChainTables, state: np.ndarray) -> None:
        self.tables = tables
        self.rot, self.pos, self.axes, self.pivots = pose_chain(
            np.ascontiguousarray(state, dtype=np.float64), tables.parents, tables.offsets,
            tables.factor_start, tables.factor_count, tables.factor_dof, tables.factor_kind,
            tables.factor_axis, tables.body_to_camera,
        )  # fmt: skip

    def points(self, parts: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """(N,) parts and (N, 3) rest-pose points on them -> (N, 3) camera-frame positions."""
        local = rest - self.tables.origins[parts]
        return np.einsum("nij,nj->ni", self.rot[parts], local) + self.pos[parts]

    def point_jacobian(self, part: int, x: np.ndarray) -> np.ndarray:
        """(3, D) dx/dtheta of the camera-frame point x carried by `part`."""
        jac = np.zeros((3, len(self.axes)))
        for d in np.flatnonzero(self.tables.moves[part]):
            jac[:, d] = point_velocity(np.asarray(x, np.float64), d, self.axes, self.pivots)
        return jac
