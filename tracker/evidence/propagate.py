"""Evidence propagation: bring a head/hand/foot detection into the pose with the unscented transform.

A detection says "a point of part i is here". That point's position depends on the state through
W^i(X) = X^1 ... X^parent(i) X^i, a nonlinear function of the degrees of freedom on the chain from
the root to part i. Sigma points over those degrees of freedom give a statistical linearisation
y ~ A x + b with error covariance Omega; with a Gaussian prior around the current estimate the most
likely state given the detection is then a closed-form (Kalman) update. The linearisation is
repeated around each new estimate, the prior kept where it was, until the estimate settles
(iterated posterior linearisation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.model.body import BodyModel
from tracker.model.skeleton import DOFS, LOWER, PARENTS, PARTS, TRUNK_PARTS, UPPER
from tracker.params import EvidenceParams

_PINNED_VAR = 1e-10  # prior variance of a joint held at its limit


@dataclass(frozen=True)
class Anchor:
    """The model point a detection of `label` stands for: `rest` (body frame, rest pose) on
    `part`; the sensor sees the surface, `surface_m` nearer the camera than that point."""

    label: str
    name: str  # e.g. "l_hand"
    part: int
    rest: np.ndarray
    surface_m: float
    # Rest-pose ends of the stretch of the part a detection may lie anywhere on (the hand: wrist
    # to fingertip, where a curled or foreshortened hand puts the extremum); None: the point.
    span: tuple[np.ndarray, np.ndarray] | None = None


def anchors(model: BodyModel) -> dict[str, list[Anchor]]:
    """Each detection label's candidate model points, placed where the detector's extrema lie on
    the bundled recordings: 8 cm beyond the head centre, 12 cm beyond the wrist along the hand,
    the front of the foot at ankle height."""
    sk = model.skeleton
    out: dict[str, list[Anchor]] = {"head": [], "hand": [], "foot": []}
    centre = sk.landmarks["head"][1]
    up = (sk.ends["crown"] - centre) / np.linalg.norm(sk.ends["crown"] - centre)
    out["head"].append(Anchor("head", "head", PARTS["head"], centre + 0.08 * up, 0.05))
    for side, word in (("l", "left"), ("r", "right")):
        wrist = sk.landmarks[f"{word}_wrist"][1]
        tip = sk.ends[f"{side}_fingertip"]
        hand = wrist + 0.12 * (tip - wrist) / np.linalg.norm(tip - wrist)
        out["hand"].append(Anchor("hand", f"{side}_hand", PARTS[f"{side}_hand"], hand, 0.03, (wrist, tip)))
        ankle = sk.landmarks[f"{word}_ankle"][1]
        foot = ankle + np.array([0.0, -0.03, 0.09])
        out["foot"].append(Anchor("foot", f"{side}_foot", PARTS[f"{side}_foot"], foot, 0.03))
    return out


def anchor_positions(model: BodyModel, states: np.ndarray, anchor: Anchor) -> np.ndarray:
    """Where the sensor would see the anchor for N states -> (N, 3), camera frame: the anchor
    moved towards the camera by its surface offset."""
    return anchor_group_positions(model, states, [anchor])[:, 0]


def anchor_group_positions(model: BodyModel, states: np.ndarray, group: list[Anchor]) -> np.ndarray:
    """`anchor_positions` of several anchors at once -> (N, A, 3): the body posed once."""
    p = model.points_on_parts(states, np.array([a.part for a in group]), np.array([a.rest for a in group]))
    return towards_camera(p, np.array([a.surface_m for a in group])[None, :, None])


def towards_camera(points: np.ndarray, surface_m: float | np.ndarray) -> np.ndarray:
    """Camera-frame points moved `surface_m` towards the camera: where the sensor sees the
    surface in front of a point inside the body."""
    return points - surface_m * points / np.linalg.norm(points, axis=-1, keepdims=True)


def span_distance(model: BodyModel, state: np.ndarray, anchor: Anchor, position: np.ndarray) -> float:
    """How far a detection at `position` is from the anchor's span in `state` (m), the span seen
    from the camera like the anchor. Only for anchors that have a span."""
    ends = model.points_on_parts(state[None], np.array([anchor.part] * 2), np.array(anchor.span))[0]
    ends = towards_camera(ends, anchor.surface_m)
    axis = ends[1] - ends[0]
    t = float(np.clip(np.dot(position - ends[0], axis) / np.dot(axis, axis), 0.0, 1.0))
    return float(np.linalg.norm(ends[0] + t * axis - position))


def chain_dofs(part: int) -> list[int]:
    """Degrees of freedom on the chain from the root to `part`, root first."""
    chain = set()
    while part >= 0:
        chain.add(part)
        part = PARENTS[part]
    return [d for d, dof in enumerate(DOFS) if dof.part in chain]


def prior_std(dofs: list[int], params: EvidenceParams) -> np.ndarray:
    """How far each degree of freedom may move for a detection: the root and trunk hardly (one
    detection must not drag the body), the limb freely."""
    std = []
    for d in dofs:
        dof = DOFS[d]
        if dof.kind == "t":
            std.append(params.prior_root_m)
        elif dof.part in TRUNK_PARTS:
            std.append(params.prior_trunk_rad)
        else:
            std.append(params.prior_limb_rad)
    return np.array(std)


@dataclass
class Propagation:
    """The posterior mode given one detection, and how it got there."""

    state: np.ndarray
    predicted: np.ndarray  # (3,) where the anchor is seen in `state`
    iterations: int


def _sigma_points(mean: np.ndarray, cov: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean and the 2n symmetric sigma points mean +- alpha sqrt(n) along the principal
    axes of `cov`, with their covariance weights 1 / (2 n alpha^2). A small alpha keeps the
    points near the estimate, where the chain is close to linear."""
    n = len(mean)
    values, vectors = np.linalg.eigh(cov)
    root = vectors * (alpha * np.sqrt(n * np.clip(values, 1e-12, None)))
    points = np.concatenate([mean[None], mean + root.T, mean - root.T])
    weights = np.full(2 * n + 1, 1.0 / (2 * n * alpha**2))
    weights[0] = 0.0
    return points, weights


def _update(x0: np.ndarray, var0: np.ndarray, a: np.ndarray, r: np.ndarray, y_mean: np.ndarray,
            mean: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Posterior mode for the prior N(x0, diag(var0)) and the measurement linearised at `mean`."""
    pa = var0[:, None] * a.T  # n x 3
    return x0 + pa @ np.linalg.solve(a @ pa + r, target - (y_mean + a @ (x0 - mean)))


def propagate(model: BodyModel, state: np.ndarray, anchor: Anchor, target: np.ndarray,
              params: EvidenceParams) -> Propagation:
    """MAP state given that `anchor` is seen at `target` (camera frame, m), starting from `state`."""
    dofs = chain_dofs(anchor.part)
    lower, upper = LOWER[dofs], UPPER[dofs]
    x0 = np.clip(state[dofs].astype(np.float64), lower, upper)
    var0 = prior_std(dofs, params) ** 2
    r = np.eye(3) * params.measurement_m**2
    target = np.asarray(target, dtype=np.float64)
    mean = x0.copy()
    full = np.repeat(state[None].astype(np.float64), 2 * len(dofs) + 1, axis=0)
    iterations = 0
    while iterations < params.iterations:
        iterations += 1
        p0 = np.diag(var0)
        points, wc = _sigma_points(mean, p0, params.sigma_spread)
        full[:, dofs] = points
        y = anchor_positions(model, full, anchor)
        dx, dy = points - mean, y - y[0]
        spread = (wc[:, None] * dx).T @ dx  # the points' own covariance, p0 scaled by alpha^2
        a = np.linalg.solve(spread, (wc[:, None] * dx).T @ dy).T  # 3 x n: y ~ y0 + a (x - mean)
        free, held = np.ones(len(dofs), bool), mean.copy()
        for _ in range(len(dofs)):
            # Joints the update would push past a limit stop there and leave the rest of the
            # move to the others: solve again with them held at the limit.
            prior_mean = np.where(free, x0, held)
            prior_var = np.where(free, var0, _PINNED_VAR)
            step = _update(prior_mean, prior_var, a, r, y[0], mean, target) - mean
            largest = float(np.max(np.abs(step)))
            if largest > params.max_step_rad:
                step *= params.max_step_rad / largest  # a trust region: the linearisation is local
            new_mean = mean + step
            beyond = free & ((new_mean < lower) | (new_mean > upper))
            if not beyond.any():
                break
            free &= ~beyond
            held = np.where(beyond, np.clip(new_mean, lower, upper), held)
        new_mean = np.clip(new_mean, lower, upper)
        moved = float(np.max(np.abs(new_mean - mean)))
        mean = new_mean
        if moved < params.tolerance_rad:
            break
    out = state.astype(np.float64).copy()
    out[dofs] = mean
    return Propagation(out, anchor_positions(model, out[None], anchor)[0], iterations)
