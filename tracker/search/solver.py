"""The per-frame solver: damped Gauss-Newton (Levenberg-Marquardt) on an articulated ICP objective.

After Ganapathi, Plagemann, Koller and Thrun (ECCV 2012): the pose that minimises, in nats,

- data: each subject point's robust (Huber) distance to the body's surface (the tracking mesh, by
  its nearest vertex, along that vertex's normal), weighted as the
  pixels it stands for over `likelihood.scale_m` (so a point a little off costs what the rendered
  likelihood charges for those pixels);
- free space: the body's camera-facing surface samples where the sensor saw through (tracker.search.terms),
  weighted the same way by the pixels a sample covers;
- the constant-velocity prior (tracker.search.prior) as a quadratic about the prediction;
- no interpenetration of a forearm or hand with the trunk, or of the two legs;
- optional point targets (a detection's part pulled to where it was seen);

inside the joint limits (an active set: a freedom at its limit that the step would push beyond is
held there). Correspondences are found again at every evaluation. One evaluation poses the chain
once and fills every row in numba kernels: a fraction of a millisecond for 1,200 points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba
import numpy as np

from tracker.io.recording import Frame, Intrinsics
from tracker.model.body import BodyModel
from tracker.model.kinematics import PosedChain
from tracker.model.skeleton import LOWER, N_DOF, PARTS, UPPER
from tracker.observe.preprocess import Preprocessed
from tracker.params import SolverParams
from tracker.search.prior import Gaussian, wrap_yaw
from tracker.search.terms import (
    accumulate,
    collision_rows,
    data_rows,
    free_space_rows,
    skin_posed,
    symmetrise,
)

_GRID_CELL_M = 0.05  # the nearest-vertex search's grid (the tracking mesh's edges are ~4.5 cm)

# Capsule pairs that must not overlap: a forearm or hand in the trunk, one leg in the other.
_TRUNK = ("pelvis", "abdomen", "chest")
COLLISION_PARTS: tuple[tuple[str, str], ...] = (
    *((f"{s}_{limb}", t) for s in "lr" for limb in ("forearm", "hand") for t in _TRUNK),
    *((f"l_{a}", f"r_{b}") for a in ("thigh", "shin", "foot") for b in ("thigh", "shin", "foot")),
)


@dataclass(frozen=True, eq=False)
class SolverFrame:
    """One frame as the solver sees it, made once per frame (`solver_frame`).

    points: (N, 3) subject points, at most `solver.points` of them; pixels_per_point: the subject
    pixels each stands for; depth: (H, W) metres, 0 where unmeasured; subject, unknown: (H, W)
    bool (unknown: unmeasured pixels by the subject, which may hold body); near: (H, W, 2) float
    (u, v) of each pixel's nearest subject pixel.
    """

    points: np.ndarray
    pixels_per_point: float
    depth: np.ndarray
    subject: np.ndarray
    unknown: np.ndarray
    near: np.ndarray
    intrinsics: Intrinsics


def solver_frame(frame: Frame, pre: Preprocessed, params: SolverParams) -> SolverFrame:
    """The subsampled points, the depth with its subject and the nearest-subject-pixel map."""
    pts = np.asarray(pre.points, np.float64)
    n = len(pts)
    if n > params.points:
        pts = pts[np.linspace(0, n - 1, params.points).astype(np.int64)]
    subject = np.ascontiguousarray(pre.subject_mask, dtype=np.bool_)
    depth = np.nan_to_num(np.asarray(frame.depth, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    depth = np.where(pre.valid, depth, 0.0)
    unknown = np.zeros_like(subject)
    if params.unknown_px and subject.any():
        size = 2 * params.unknown_px + 1
        near_subject = cv2.dilate(subject.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        unknown = near_subject & (depth <= 0.0) & ~subject
    near = np.zeros(subject.shape + (2,))
    if subject.any():
        _, labels = cv2.distanceTransformWithLabels((~subject).astype(np.uint8), cv2.DIST_L2, 3,
                                                    labelType=cv2.DIST_LABEL_PIXEL)  # fmt: skip
        vs, us = np.nonzero(subject)
        where = np.zeros((int(labels.max()) + 1, 2))
        where[labels[vs, us]] = np.stack([us, vs], axis=1)
        near = where[labels]
    return SolverFrame(pts, max(int(subject.sum()), 1) / max(len(pts), 1), depth, subject, unknown,
                       np.ascontiguousarray(near), frame.intrinsics)  # fmt: skip


@dataclass(frozen=True)
class PointTarget:
    """A rest-pose point on `part` that should be seen at `target` (camera frame), std `sigma_m`."""

    part: int
    rest: np.ndarray
    target: np.ndarray
    sigma_m: float


@dataclass
class Solution:
    """Where the solver ended, what it cost (nats, lower is better) and how it got there."""

    state: np.ndarray
    cost: float
    iterations: int
    costs: list[float] = field(default_factory=list)  # after each accepted step (first: the start)
    data_rms_m: float = float("nan")  # root mean square point-to-surface distance at the end


@dataclass
class _Rows:
    cost: float
    hessian: np.ndarray
    gradient: np.ndarray
    data_rms_m: float


class Solver:
    """The objective of one body on one frame; `solve` minimises it from a start."""

    def __init__(self, model: BodyModel, frame: SolverFrame, params: SolverParams, scale_m: float) -> None:
        self.model = model
        self.frame = frame
        self.params = params
        self.scale_m = scale_m
        self.tables = model.chain_tables
        proxy = model.proxy
        self.cap_part = proxy.parts.astype(np.int64)
        self.cap_ends = np.ascontiguousarray(proxy.ends, np.float64)
        self.cap_radii = np.ascontiguousarray(proxy.radii, np.float64)
        mesh = model.tracking_mesh
        self.rest = np.ascontiguousarray(mesh.rest_vertices, np.float64)
        self.bones = np.ascontiguousarray(mesh.bone_indices, np.int64)
        self.weights = np.ascontiguousarray(mesh.bone_weights, np.float64)
        self.faces = np.ascontiguousarray(mesh.faces, np.int64)
        self.sample_part, self.samples, self.normals = model.surface_samples(params.sample_spacing_m)
        index = {int(p): c for c, p in enumerate(self.cap_part)}
        self.pairs = np.array([(index[PARTS[a]], index[PARTS[b]]) for a, b in COLLISION_PARTS
                               if PARTS[a] in index and PARTS[b] in index], dtype=np.int64).reshape(-1, 2)
        n, s, c = len(frame.points), len(self.samples), len(self.pairs)
        self._buffers = (np.zeros(n), np.zeros((n, N_DOF)), np.zeros(2 * s), np.zeros((2 * s, N_DOF)),
                         np.zeros(2 * s, np.int64), np.zeros(c), np.zeros((c, N_DOF)))  # fmt: skip
        self._posed = (np.zeros_like(self.rest), np.zeros_like(self.rest))  # vertices, normals
        self._rms_of: dict[bytes, float] = {}  # each solve's end, so that the result's is not posed again
        self._last_end: tuple[bytes, Gaussian | None, tuple, _Rows] | None = None  # the last solve's end

    def evaluate(self, state: np.ndarray, prior: Gaussian | None = None,
                 targets: tuple[PointTarget, ...] = ()) -> float:
        """The objective at `state` (nats)."""
        return self._rows(state, prior, targets).cost

    def data_rms_m(self, state: np.ndarray) -> float:
        """Root mean square distance of the subject points from the body at `state` (metres): the
        data kernel alone, without the other terms or the normal equations."""
        r_d, j_d = self._buffers[0], self._buffers[1]
        if not len(r_d):
            return float("nan")
        known = self._rms_of.get(np.asarray(state, np.float64).tobytes())
        if known is not None:
            return known
        chain, t = PosedChain(self.tables, state), self.tables
        self._data_rows((chain.rot, chain.pos, t.origins, chain.axes, chain.pivots, t.moves), r_d, j_d)
        return float(np.sqrt(np.mean(r_d**2)))

    def nearest_vertices(self, state: np.ndarray) -> np.ndarray:
        """(N,) the tracking-mesh vertex each subject point is matched to at `state`."""
        chain, t = PosedChain(self.tables, state), self.tables
        r_d, j_d = self._buffers[0], self._buffers[1]
        return self._data_rows((chain.rot, chain.pos, t.origins, chain.axes, chain.pivots, t.moves), r_d, j_d)

    def residuals(self, state: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each kernel term's owing residuals and Jacobian rows at `state` (copies), for tests and
        plots: {"data", "free_space", "collision"} -> ((M,), (M, D))."""
        chain = PosedChain(self.tables, state)
        return {name: (r.copy(), j.copy()) for name, (r, j, _) in self._kernel_rows(chain).items()}

    def solve(self, start: np.ndarray, prior: Gaussian | None = None, *, iterations: int | None = None,
              free: np.ndarray | None = None, targets: tuple[PointTarget, ...] = ()) -> Solution:
        """Levenberg-Marquardt from `start` over the freedoms `free` ((D,) bool; None: all) for at
        most `iterations` evaluations (default `solver.iterations`), stopping once no freedom moves
        more than `solver.min_step_rad`."""
        p = self.params
        n_iter = p.iterations if iterations is None else iterations
        mask = np.ones(N_DOF, bool) if free is None else np.asarray(free, bool)
        x = np.clip(np.asarray(start, np.float64), LOWER, UPPER)
        memo = self._last_end
        if memo is not None and memo[1] is prior and memo[2] is targets and memo[0] == x.tobytes():
            rows = memo[3]  # a solve that goes on from where the last one ended (the trunk's)
        else:
            rows = self._rows(x, prior, targets)
        costs = [rows.cost]
        lam = p.damping
        used = 0
        while used < n_iter:
            used += 1
            step = _lm_step(rows.hessian, rows.gradient, lam, mask, x)
            candidate = np.clip(x + step, LOWER, UPPER)
            trial = self._rows(candidate, prior, targets)
            if trial.cost < rows.cost:
                moved = float(np.max(np.abs(candidate - x)))
                x, rows = candidate, trial
                costs.append(rows.cost)
                lam = max(lam * 0.3, 1e-9)
                if moved < p.min_step_rad:
                    break
            else:
                lam *= 10.0
                if lam > 1e8:
                    break
        self._rms_of[x.tobytes()] = rows.data_rms_m
        self._last_end = (x.tobytes(), prior, targets, rows)
        return Solution(x, rows.cost, used, costs, rows.data_rms_m)

    # --- the objective ----------------------------------------------------------------

    def _kernel_rows(self, chain: PosedChain) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """name -> (residuals, Jacobian rows, per-row cost weight) of the kernel terms' owing rows."""
        f, t, p = self.frame, self.tables, self.params
        k = f.intrinsics
        geo = (chain.rot, chain.pos, t.origins, chain.axes, chain.pivots, t.moves)
        r_d, j_d, r_f, j_f, rows_f, r_c, j_c = self._buffers  # the kernels zero what they write
        if len(r_d):
            self._data_rows(geo, r_d, j_d)
        written = 0
        if p.free_space > 0 and f.subject.any():
            written = free_space_rows(self.samples, self.normals, self.sample_part, *geo, f.depth,
                                      f.subject, f.unknown, f.near, k.fx, k.fy, k.cx, k.cy, p.margin_m,
                                      p.tolerance_m, r_f, j_f, rows_f)  # fmt: skip
        if len(self.pairs):
            collision_rows(self.pairs, p.collision_share, self.cap_part, self.cap_ends, self.cap_radii,
                           *geo, r_c, j_c)  # fmt: skip
        owing = rows_f[:written]
        # Pixels a surface sample covers, at the depth of the body's root.
        z = max(float(chain.pos[0, 2]), 0.3)
        per_sample = (p.sample_spacing_m * k.fx / z) * (p.sample_spacing_m * k.fy / z)
        free_weight = p.free_space * per_sample / self.scale_m
        return {
            "data": (r_d, j_d, np.full(len(r_d), f.pixels_per_point / self.scale_m)),
            "free_space": (r_f[owing], j_f[owing], np.full(written, free_weight)),
            "collision": (r_c, j_c, np.full(len(r_c), 0.5 / p.collision_m**2)),  # 0.5 r^2 / sigma^2
        }

    def _data_rows(self, geo: tuple, r_out: np.ndarray, j_out: np.ndarray) -> np.ndarray:
        """The data term's rows: the mesh posed, then each point against its nearest vertex
        (returned, (N,))."""
        verts, normals = self._posed
        skin_posed(self.rest, self.bones, self.weights, self.faces, *geo[:3], verts, normals)
        return data_rows(self.frame.points, self.rest, self.bones, self.weights, verts, normals, *geo,
                  _GRID_CELL_M, r_out, j_out)  # fmt: skip

    def _rows(self, state: np.ndarray, prior: Gaussian | None, targets: tuple[PointTarget, ...]) -> _Rows:
        chain = PosedChain(self.tables, state)
        terms = self._kernel_rows(chain)
        delta = self.params.huber_m
        cost, hessian, gradient = 0.0, np.zeros((N_DOF, N_DOF)), np.zeros(N_DOF)
        for name, (r, j, c) in terms.items():
            if len(r):
                cost += accumulate(r, j, c, 0.0 if name == "collision" else delta, hessian, gradient)
        symmetrise(hessian)
        for target in targets:
            x = chain.points(np.array([target.part]), target.rest[None])[0]
            jac = chain.point_jacobian(target.part, x)
            r = x - target.target
            w = 1.0 / target.sigma_m**2
            cost += 0.5 * w * float(r @ r)
            hessian += w * jac.T @ jac
            gradient += w * jac.T @ r
        if prior is not None:
            w = self.params.prior_weight
            r = wrap_yaw(state - prior.mean) / prior.sigma
            cost += 0.5 * w * float(r @ r)
            hessian[np.diag_indices(N_DOF)] += w / prior.sigma**2
            gradient += w * r / prior.sigma
        r_d = terms["data"][0]
        rms = float(np.sqrt(np.mean(r_d**2))) if len(r_d) else float("nan")
        return _Rows(cost, hessian, gradient, rms)


def _lm_step(hessian: np.ndarray, gradient: np.ndarray, lam: float, free: np.ndarray,
             x: np.ndarray) -> np.ndarray:
    """The damped Gauss-Newton step over the free freedoms; a freedom at a limit that the step
    would push beyond is held and the step solved again without it."""
    return _damped_step(hessian, gradient, lam, free, x, LOWER, UPPER)


@numba.njit(cache=True, nogil=True)
def _damped_step(hessian, gradient, lam, free, x, lower, upper):
    n = len(x)
    active = free.copy()
    step = np.zeros(n)
    for _ in range(3):
        idx = np.flatnonzero(active)
        m = len(idx)
        if m == 0:
            return np.zeros(n)
        h = np.empty((m, m))
        g = np.empty(m)
        for a in range(m):
            g[a] = gradient[idx[a]]
            for b in range(m):
                h[a, b] = hessian[idx[a], idx[b]]
            h[a, a] += lam * h[a, a] + 1e-6 * lam + 1e-12
        sub = -np.linalg.solve(h, g)
        step = np.zeros(n)
        pushing = False
        for a in range(m):
            d = idx[a]
            step[d] = sub[a]
            if (x[d] <= lower[d] + 1e-9 and sub[a] < 0) or (x[d] >= upper[d] - 1e-9 and sub[a] > 0):
                active[d] = False
                pushing = True
        if not pushing:
            break
    return step
