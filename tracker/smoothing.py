"""Causal smoothing of the output joints: a one-euro filter per joint (Casiez et al., CHI 2012).

A fixed low-pass filter trades jitter for lag. The one-euro filter raises its cut-off with the
joint's speed, so a joint standing still is smoothed hard while a fast reach passes almost
unfiltered. It only looks at past frames, so it works live. One strength in 0..1 sets it: 0
passes the joints through unchanged, 1 smooths hardest. The tracker keeps its own raw estimate
(its motion prior needs it); only what goes out is smoothed.
"""

from __future__ import annotations

import math

import numpy as np

CUTOFF_AT_0_HZ = 8.0  # the slowest cut-off at strength near 0 ...
CUTOFF_AT_1_HZ = 0.4  # ... and at strength 1; geometric in between
BETA_PER_M = 3.0  # cut-off rises this many Hz per m/s of joint speed
DERIVATIVE_CUTOFF_HZ = 1.0  # the speed estimate's own low-pass


def min_cutoff_hz(strength: float) -> float:
    """The cut-off of a joint at rest for a strength in (0, 1]."""
    return CUTOFF_AT_0_HZ * (CUTOFF_AT_1_HZ / CUTOFF_AT_0_HZ) ** strength


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray | float:
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


class JointSmoother:
    """One-euro filter over (J, 3) joint positions, one frame at a time.

    A joint without an estimate (NaN) comes out NaN and starts afresh when it comes back, so a
    lost track never drags the next one.
    """

    def __init__(self, strength: float) -> None:
        if not 0.0 <= strength <= 1.0:
            raise ValueError(f"smoothing strength must be within [0, 1], got {strength}")
        self.strength = strength
        self._x: np.ndarray | None = None  # (J, 3) last output
        self._speed: np.ndarray | None = None  # (J,) filtered speed, m/s
        self._time = 0.0

    def update(self, joints: np.ndarray, time_s: float) -> np.ndarray:
        """The smoothed (J, 3) joints of this frame, taken at `time_s` seconds."""
        x = np.asarray(joints, np.float64)
        if self.strength == 0.0:
            return x.copy()
        known = np.isfinite(x).all(axis=1)
        if self._x is None or time_s <= self._time:
            self._x, self._speed, self._time = x.copy(), np.zeros(len(x)), time_s
            return x.copy()
        dt = time_s - self._time
        fresh = known & ~np.isfinite(self._x).all(axis=1)
        speed = np.linalg.norm(x - self._x, axis=1) / dt
        a_d = _alpha(DERIVATIVE_CUTOFF_HZ, dt)
        self._speed = np.where(known & ~fresh, self._speed + a_d * (np.nan_to_num(speed) - self._speed), 0.0)
        a = _alpha(min_cutoff_hz(self.strength) + BETA_PER_M * self._speed, dt)[:, None]
        out = np.where(fresh[:, None], x, self._x + a * (x - self._x))
        self._x, self._time = np.where(known[:, None], out, np.nan), time_s
        return self._x.copy()


def smooth_joints(joints: np.ndarray, times: np.ndarray, strength: float) -> np.ndarray:
    """(T, J, 3) joints taken at `times` (T,) seconds -> the causally smoothed (T, J, 3)."""
    smoother = JointSmoother(strength)
    return np.stack([smoother.update(j, float(t)) for j, t in zip(joints, times, strict=True)])
