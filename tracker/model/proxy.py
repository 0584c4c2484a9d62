"""The solver's proxy of the body: one round tapered capsule per part, fitted to the tracking mesh.

The solver's free-space term checks samples of the body's surface against the image, and its
interpenetration term keeps limbs apart; capsules give both cheaply, with exact derivatives. (Its
data term measures points against the tracking mesh itself: one capsule per part left the
objective's minimum 17 mm per joint from the true pose.) Each part's capsule is fitted to the
mesh vertices that part carries most (its axis the vertices' principal direction, its two radii a
straight-line fit of their distance from the axis), so the solver and the rendered likelihood see
one body. Built once per body shape (`BodyModel.proxy`).

A capsule here is the segment a-b with the radius running linearly from ra at a to rb at b; the
distance of a point to it is taken at the nearest point of the segment, less the radius there
(exact for ra = rb, within a few millimetres for the tapers of a body).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.model.skin import SkinnedMesh

MIN_VERTICES = 12  # a part with fewer dominant vertices has no capsule of its own
CORE = (0.15, 0.85)  # the share of the axis whose vertices fit the radii: the caps are round ends


@dataclass(frozen=True, eq=False)
class BodyProxy:
    """Capsules of the rest pose, in the body frame, metres.

    parts: (C,) the part each capsule moves with; ends: (C, 2, 3) its end points a, b;
    radii: (C, 2) its radius at a and at b.
    """

    parts: np.ndarray
    ends: np.ndarray
    radii: np.ndarray

    def __len__(self) -> int:
        return len(self.parts)

    def surface_samples(self, spacing_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points about `spacing_m` apart over every capsule's side and end caps, rest pose:
        (S,) the part each moves with, (S, 3) positions and (S, 3) outward unit normals (the
        taper's tilt ignored). What the free-space term checks against the image."""
        parts, points, normals = [], [], []
        for c in range(len(self)):
            a, b = self.ends[c]
            ra, rb = self.radii[c]
            axis = b - a
            length = float(np.linalg.norm(axis))
            along = axis / length if length > 1e-9 else np.array([0.0, 1.0, 0.0])
            e1 = np.cross(along, [1.0, 0.0, 0.0] if abs(along[0]) < 0.9 else [0.0, 0.0, 1.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(along, e1)
            rings = max(1, int(np.ceil(length / spacing_m)))
            out: list[tuple[np.ndarray, np.ndarray]] = []
            for s in (np.arange(rings) + 0.5) / rings:
                r = ra + s * (rb - ra)
                around = max(6, int(np.ceil(2 * np.pi * r / spacing_m)))
                for phi in 2 * np.pi * np.arange(around) / around:
                    n = np.cos(phi) * e1 + np.sin(phi) * e2
                    out.append((a + s * axis + r * n, n))
            for end, r, sign in ((a, ra, -1.0), (b, rb, 1.0)):  # a pole and a ring at 45 degrees
                out.append((end + sign * r * along, sign * along))
                around = max(4, int(np.ceil(2 * np.pi * r * 0.7 / spacing_m)))
                for phi in 2 * np.pi * np.arange(around) / around:
                    n = np.sqrt(0.5) * (np.cos(phi) * e1 + np.sin(phi) * e2 + sign * along)
                    out.append((end + r * n, n))
            parts += [int(self.parts[c])] * len(out)
            points += [p for p, _ in out]
            normals += [n for _, n in out]
        return np.array(parts, dtype=np.int64), np.array(points), np.array(normals)

    def posed_ends(self, skin_matrices: np.ndarray) -> np.ndarray:
        """(B, 4, 4) skinning matrices of one pose -> (C, 2, 3) end points in the camera frame."""
        m = np.asarray(skin_matrices, np.float64)[self.parts]  # C x 4 x 4
        return np.einsum("cij,cej->cei", m[:, :3, :3], self.ends) + m[:, None, :3, 3]

    def distances(self, points: np.ndarray, skin_matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) camera-frame points -> (N,) signed distance to the nearest capsule's surface
        (negative inside) and (N,) that capsule's index."""
        d = capsule_distances(np.asarray(points, np.float64), self.posed_ends(skin_matrices), self.radii)
        nearest = np.argmin(d, axis=1)
        return d[np.arange(len(d)), nearest], nearest


def capsule_distances(points: np.ndarray, ends: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N, 3) points, (C, 2, 3) end points, (C, 2) radii -> (N, C) signed surface distances."""
    a, axis = ends[:, 0], ends[:, 1] - ends[:, 0]  # C x 3
    length2 = np.maximum(np.einsum("ci,ci->c", axis, axis), 1e-12)
    rel = points[:, None, :] - a[None]  # N x C x 3
    s = np.clip(np.einsum("nci,ci->nc", rel, axis) / length2, 0.0, 1.0)
    gap = np.linalg.norm(rel - s[..., None] * axis[None], axis=2)
    return gap - (radii[None, :, 0] + s * (radii[None, :, 1] - radii[None, :, 0]))


def fit_proxy(mesh: SkinnedMesh, n_parts: int) -> BodyProxy:
    """One capsule per part of `n_parts` that carries at least MIN_VERTICES vertices most."""
    rest = mesh.rest_vertices.astype(np.float64)
    dominant = mesh.bone_indices[np.arange(mesh.n_vertices), np.argmax(mesh.bone_weights, axis=1)]
    parts, ends, radii = [], [], []
    for part in range(n_parts):
        verts = rest[dominant == part]
        if len(verts) < MIN_VERTICES:
            continue
        a, b, ra, rb = _fit_capsule(verts)
        parts.append(part)
        ends.append((a, b))
        radii.append((ra, rb))
    return BodyProxy(np.array(parts), np.array(ends), np.array(radii))


def _fit_capsule(verts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Axis along the vertices' principal direction; radii a least-squares line of their distance
    from it over the core of the axis; ends pulled in by the radius, so the caps reach the extremes."""
    centre = verts.mean(axis=0)
    _, _, vt = np.linalg.svd(verts - centre, full_matrices=False)
    axis = vt[0]
    t = (verts - centre) @ axis
    r = np.linalg.norm(verts - centre - t[:, None] * axis, axis=1)
    lo, hi = float(t.min()), float(t.max())
    u = (t - lo) / max(hi - lo, 1e-9)
    core = (u >= CORE[0]) & (u <= CORE[1])
    if core.sum() < 3:
        core = np.ones_like(core)
    slope, intercept = np.polyfit(u[core], r[core], 1) if np.ptp(u[core]) > 1e-6 else (0.0, r.mean())
    ra, rb = max(float(intercept), 0.005), max(float(intercept + slope), 0.005)
    ta, tb = lo + ra, hi - rb
    if ta > tb:  # shorter than its caps: a ball at the middle
        ta = tb = 0.5 * (lo + hi)
        ra = rb = 0.5 * (hi - lo)
    return centre + ta * axis, centre + tb * axis, ra, rb
