"""Moves of a limb's end: the wrist or ankle pushed along the camera's axes, and the elbow or
knee swung about the line from shoulder to wrist (hip to ankle) with the end held; and the root
moved with every limb's elbow, knee, wrist and ankle held.

Coordinate-wise climbing turns one joint at a time. A hand or foot a few centimetres off its
pixels needs the shoulder's (hip's) three angles and the elbow (knee) to change together: no
single angle helps, so the climb stops short, and the pixels of a thin limb are lost. These
moves are those joint changes, from the Jacobian of the end's position at the current pose
(the least joint change that moves the end by a given step), one per limb in each step, so the
limbs' moves share batches as the single joints' do.
"""

from __future__ import annotations

import numpy as np

from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.skeleton import DOF_NAMES, DOFS
from tracker.search.climb import Move


def _limb(side: str, top: str, mid: str, end: str) -> tuple[list[int], int, int]:
    """A limb's freedoms that move its end (the top joint's three angles and the middle joint's
    flexion), its middle joint and its end joint."""
    long = {"l": "left", "r": "right"}[side]
    dofs = [DOF_NAMES.index(f"{side}_{top}.{a}") for a in ("rx", "ry", "rz")]
    return (dofs + [DOF_NAMES.index(f"{side}_{mid}.flex")], JOINT_NAMES.index(f"{long}_{mid}"),
            JOINT_NAMES.index(f"{long}_{end}"))  # fmt: skip


_LIMBS = tuple(_limb(side, *names) for names in (("shoulder", "elbow", "wrist"), ("hip", "knee", "ankle"))
               for side in ("l", "r"))  # fmt: skip
_EPS = 1e-4  # radians, for the numerical Jacobian
_DAMPING = 1e-4  # m^2: keeps the least-change solve finite when the limb is straight


def end_steps(model: BodyModel, state: np.ndarray, dofs: set[int], per_unit_m: float) -> list[list[Move]]:
    """Four steps (end along x, y, z; the middle joint's swing), each with one move per limb whose
    freedoms are all in `dofs`. A move's unit moves the end (or the middle joint) by
    `per_unit_m` metres, so a grid that spans +-h on an angle spans +-h x per_unit_m there."""
    limbs = [limb for limb in _LIMBS if set(limb[0]) <= dofs]
    if not limbs:
        return []
    columns = [d for limb_dofs, _, _ in limbs for d in limb_dofs]
    per_dof = _joint_derivatives(model, state, columns)
    steps: list[list[Move]] = [[] for _ in range(4)]
    first = 0
    for limb_dofs, mid, end in limbs:
        rows = slice(first, first + len(limb_dofs))
        first += len(limb_dofs)
        j_end = per_dof[rows, end].T  # 3 x k
        j_mid = per_dof[rows, mid].T
        least = j_end.T @ np.linalg.inv(j_end @ j_end.T + _DAMPING * np.eye(3))  # k x 3
        for axis in range(3):
            steps[axis].append(Move(limb_dofs[0], _direction(state, limb_dofs, least[:, axis] * per_unit_m)))
        swing = np.linalg.svd(j_end)[2][-1]  # joint change that leaves the end where it is
        reach = float(np.linalg.norm(j_mid @ swing))
        if reach > 1e-3:
            steps[3].append(Move(limb_dofs[0], _direction(state, limb_dofs, swing * per_unit_m / reach)))
    return [step for step in steps if step]


def _direction(state: np.ndarray, dofs: list[int], values: np.ndarray) -> np.ndarray:
    v = np.zeros(len(state))
    v[dofs] = values
    return v


def held_root_steps(model: BodyModel, state: np.ndarray, per_unit_m: float) -> list[list[Move]]:
    """Three steps, the root moved along its x, y and z, each with the four limbs' angles changed
    so that their elbows, knees, wrists and ankles stay where they are (least squares, to first
    order). A limb brought back from the trunk's edge leaves the trunk a few centimetres off its
    pixels, and the trunk cannot be moved back one freedom at a time: the limbs move with it, off
    theirs (a raised arm's proposal on `max_131_01` frame 36 gained 120 nats from 3 cm of this
    move alone). A unit moves the root by `per_unit_m` metres."""
    roots = [d for d in range(3) if DOFS[d].kind == "t"]
    columns = [d for limb_dofs, _, _ in _LIMBS for d in limb_dofs]
    per_dof = _joint_derivatives(model, state, roots + columns)
    directions = np.zeros((len(roots), len(state)))
    directions[np.arange(len(roots)), roots] = 1.0
    first = len(roots)
    for limb_dofs, mid, end in _LIMBS:
        held = [mid, end]
        rows = slice(first, first + len(limb_dofs))
        first += len(limb_dofs)
        jacobian = per_dof[rows][:, held].reshape(len(limb_dofs), -1).T  # 6 x k
        moved = per_dof[: len(roots)][:, held].reshape(len(roots), -1).T  # 6 x roots: per metre
        directions[:, limb_dofs] = -np.linalg.lstsq(jacobian, moved, rcond=None)[0].T
    return [[Move(root, direction * per_unit_m)] for root, direction in zip(roots, directions, strict=True)]


def _joint_derivatives(model: BodyModel, state: np.ndarray, dofs: list[int]) -> np.ndarray:
    """d(joint positions) / d(each of `dofs`) at `state`, numerically, in one batch:
    len(dofs) x J x 3."""
    batch = np.repeat(state[None], len(dofs) + 1, axis=0)
    batch[np.arange(1, len(dofs) + 1), dofs] += _EPS
    joints = model.joints(batch)
    return (joints[1:] - joints[0]) / _EPS
