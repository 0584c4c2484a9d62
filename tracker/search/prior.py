"""Constant-velocity motion prior: V_t ~ N(V_{t-1}, Sigma), X_t = X_{t-1} + V_t.

The state is a vector of angles and a root position, so "composing" pose and velocity is an
addition here (with the root yaw wrapped); the prior's log density is the objective's second
term and its prediction is where each frame's search starts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.model.skeleton import DOFS, N_DOF, TRUNK_PARTS, clamp_to_limits, dof_index
from tracker.params import DynamicsParams

_YAW = dof_index("root.yaw")


def wrap_yaw(delta: np.ndarray) -> np.ndarray:
    """State differences with the yaw component brought into [-pi, pi)."""
    out = np.array(delta, dtype=np.float64, copy=True)
    out[..., _YAW] = (out[..., _YAW] + np.pi) % (2 * np.pi) - np.pi
    return out


def sigmas(params: DynamicsParams) -> np.ndarray:
    """Per-degree-of-freedom acceleration standard deviations (D,)."""
    s = np.full(N_DOF, params.accel_rot_rad)
    s[:3] = params.accel_trans_m
    return s


def predict(previous: np.ndarray, velocity: np.ndarray, params: DynamicsParams) -> np.ndarray:
    """The most likely next state: the last one moved on by the (damped) last velocity."""
    return clamp_to_limits(previous + params.velocity_damping * velocity)


def log_prior(
    states: np.ndarray, previous: np.ndarray, velocity: np.ndarray, params: DynamicsParams
) -> np.ndarray:
    """log N(V_t; damped V_{t-1}, Sigma) up to a constant, for N x D candidate states -> (N,)."""
    v = wrap_yaw(np.atleast_2d(states) - previous)
    accel = (v - params.velocity_damping * velocity) / sigmas(params)
    return -0.5 * np.sum(accel**2, axis=1)


@dataclass(frozen=True)
class Gaussian:
    """A Gaussian over states as the ICP solver takes it: mean and per-freedom std (nats)."""

    mean: np.ndarray
    sigma: np.ndarray


START_SIGMA = {"t": 0.15, "euler": 0.3, "trunk": 0.15, "limb": 3.0}  # m, rad


def start_prior(candidate: np.ndarray) -> Gaussian:
    """Where the automatic start's solver should stay near: the candidate's root (a heading the
    start tries, upright on the floor) and an unbent trunk, the limbs free. Without it, one raised
    arm's points lean and twist the whole body towards them before the arm gets there."""
    mean = np.array(candidate, dtype=np.float64)
    sigma = np.empty(N_DOF)
    for d, dof in enumerate(DOFS):
        if dof.kind in ("t", "euler"):
            sigma[d] = START_SIGMA[dof.kind]
        elif dof.part in TRUNK_PARTS:
            sigma[d] = START_SIGMA["trunk"]
            mean[d] = 0.0
        else:
            sigma[d] = START_SIGMA["limb"]
    return Gaussian(mean, sigma)


class MotionPrior:
    """`log_prior` about one previous state and velocity, as an objective (N x D -> (N,)), that also
    gives the ICP solver its quadratic form."""

    def __init__(self, previous: np.ndarray, velocity: np.ndarray, params: DynamicsParams) -> None:
        self.previous, self.velocity, self.params = previous, velocity, params
        self.gaussian = Gaussian(previous + params.velocity_damping * velocity, sigmas(params))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return log_prior(states, self.previous, self.velocity, self.params)
