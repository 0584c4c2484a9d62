"""A smooth, closed, skinned body surface generated from body measurements.

The surface is the zero set of a smooth union of tapered, elliptical capsules placed on the
rest-pose skeleton (one or more per part), extracted with marching cubes and decimated to the
wanted triangle count. Skinning weights fall off with the distance to each nearby part's
capsules, so joints bend smoothly. Everything is deterministic: same measurements, same mesh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from tracker.model.shape import BodyShape, ellipse_semi_axis
from tracker.model.skeleton import PARENTS, PARTS, Skeleton, build_skeleton
from tracker.model.skin import SkinnedMesh

# name -> (marching-cubes voxel size in metres, target triangle count)
RESOLUTIONS: dict[str, tuple[float, int]] = {"tracking": 0.016, "display": 0.008}
TARGET_FACES: dict[str, int] = {"tracking": 3000, "display": 24000}
BLEND_M = 0.025  # smooth-union radius: how softly neighbouring capsules merge
WEIGHT_FALLOFF_M = 0.018  # skinning weight halves every ~1.2 cm further from a part


@dataclass(frozen=True)
class Capsule:
    """A tapered capsule from a to b; radii may differ across x and z for torso sections."""

    part: int
    a: np.ndarray
    b: np.ndarray
    radius_a: tuple[float, float]  # (half-width along x, half-depth along z) at a
    radius_b: tuple[float, float]


def _girth_radius(girth: float) -> float:
    return girth / (2 * math.pi)


def body_capsules(shape: BodyShape, skeleton: Skeleton) -> list[Capsule]:
    """The solid primitives of the rest pose, from the measurements."""
    s, o, e = shape, skeleton.joint_origins, skeleton.ends
    scale = s.height / 1.75
    depth_ratio = 0.68
    hip_w = ellipse_semi_axis(s.hip_girth, depth_ratio)
    waist_w = ellipse_semi_axis(s.waist_girth, depth_ratio)
    chest_w = ellipse_semi_axis(s.chest_girth, 0.72)
    neck_r = _girth_radius(s.neck_girth)
    head_r = _girth_radius(s.head_girth)
    lumbar, thoracic, c7 = o[PARTS["abdomen"]], o[PARTS["chest"]], o[PARTS["head"]]
    head_center = skeleton.landmarks["head"][1]
    skull_base = skeleton.landmarks["neck"][1]
    caps = [
        Capsule(PARTS["pelvis"], np.array([0, -0.02 * scale, -0.01]), lumbar + [0, -0.02, 0],
                (hip_w - 0.02, (hip_w - 0.02) * depth_ratio), (waist_w, waist_w * depth_ratio)),
        Capsule(PARTS["abdomen"], lumbar + [0, 0.01, 0], thoracic,
                (waist_w, waist_w * depth_ratio), (chest_w * 0.96, chest_w * 0.68)),
        Capsule(PARTS["chest"], thoracic + [0, 0.02, 0], c7 + [0, -0.09 * scale, 0.0],
                (chest_w, chest_w * 0.72), (chest_w * 0.95, chest_w * 0.62)),
        Capsule(PARTS["chest"], c7 + [0, -0.09 * scale, 0.0], c7 + [0, -0.03 * scale, -0.01],
                (chest_w * 0.85, chest_w * 0.55), (neck_r * 1.6, neck_r * 1.2)),
        Capsule(PARTS["head"], c7 + [0, -0.01, 0.0], skull_base,
                (neck_r, neck_r), (neck_r * 0.95, neck_r * 0.95)),
        Capsule(PARTS["head"], head_center + [0, -0.045 * scale, 0.015 * scale],
                head_center + [0, 0.03 * scale, 0.0],
                (head_r * 0.80, head_r * 0.95), (head_r * 0.82, head_r * 0.95)),
    ]
    for side in ("l", "r"):
        clav, shoulder = o[PARTS[f"{side}_clavicle"]], o[PARTS[f"{side}_upper_arm"]]
        elbow, wrist = o[PARTS[f"{side}_forearm"]], o[PARTS[f"{side}_hand"]]
        hip, knee, ankle = o[PARTS[f"{side}_thigh"]], o[PARTS[f"{side}_shin"]], o[PARTS[f"{side}_foot"]]
        upper_r = _girth_radius(s.upper_arm_girth)
        fore_r = _girth_radius(s.forearm_girth)
        wrist_r = _girth_radius(s.wrist_girth)
        thigh_r = _girth_radius(s.thigh_girth)
        knee_r = _girth_radius(s.knee_girth)
        calf_r = _girth_radius(s.calf_girth)
        ankle_r = _girth_radius(s.ankle_girth)
        hand_end = e[f"{side}_fingertip"]
        calf = knee + 0.3 * (ankle - knee)
        caps += [
            Capsule(PARTS[f"{side}_clavicle"], clav + [0, 0.0, -0.02], shoulder,
                    (0.035 * scale, 0.035 * scale), (upper_r * 1.1, upper_r * 1.1)),
            Capsule(PARTS[f"{side}_upper_arm"], shoulder, elbow,
                    (upper_r, upper_r), (fore_r * 0.95, fore_r * 0.95)),
            Capsule(PARTS[f"{side}_forearm"], elbow, wrist,
                    (fore_r, fore_r), (wrist_r, wrist_r)),
            Capsule(PARTS[f"{side}_hand"], wrist, wrist + 0.7 * (hand_end - wrist),
                    (wrist_r * 1.05, wrist_r * 1.05), (wrist_r * 0.85, wrist_r * 0.85)),
            Capsule(PARTS[f"{side}_thigh"], hip + [0, 0.02, 0], knee,
                    (thigh_r, thigh_r), (knee_r, knee_r)),
            Capsule(PARTS[f"{side}_shin"], knee, calf, (knee_r, knee_r), (calf_r, calf_r)),
            Capsule(PARTS[f"{side}_shin"], calf, ankle, (calf_r, calf_r), (ankle_r, ankle_r)),
            Capsule(PARTS[f"{side}_foot"], e[f"{side}_heel"], e[f"{side}_toe"],
                    (ankle_r * 1.0, ankle_r * 0.9), (ankle_r * 0.9, ankle_r * 0.6)),
            Capsule(PARTS[f"{side}_foot"], ankle, e[f"{side}_heel"] + [0, 0, 0.04 * scale],
                    (ankle_r, ankle_r), (ankle_r, ankle_r)),
        ]
    return caps


@numba.njit(cache=True, inline="always")
def _capsule_distance(p0: float, p1: float, p2: float, cap: np.ndarray) -> float:
    """Approximate signed distance of a point to a capsule row (a, b, radius_a (x, z), radius_b):
    the elliptical section scaled to a unit circle, measured, scaled back."""
    ab0, ab1, ab2 = cap[3] - cap[0], cap[4] - cap[1], cap[5] - cap[2]
    q0, q1, q2 = p0 - cap[0], p1 - cap[1], p2 - cap[2]
    t = (q0 * ab0 + q1 * ab1 + q2 * ab2) / max(ab0 * ab0 + ab1 * ab1 + ab2 * ab2, 1e-12)
    t = min(max(t, 0.0), 1.0)
    rx = cap[6] + t * (cap[8] - cap[6])
    rz = cap[7] + t * (cap[9] - cap[7])
    d0, d1, d2 = q0 - t * ab0, q1 - t * ab1, q2 - t * ab2
    r_min = min(rx, rz)
    return (np.sqrt((d0 / rx) ** 2 + d1**2 / r_min**2 + (d2 / rz) ** 2) - 1.0) * r_min


@numba.njit(cache=True, nogil=True)
def _distances_kernel(points: np.ndarray, caps: np.ndarray) -> np.ndarray:
    out = np.empty((len(caps), len(points)))
    for i in range(len(points)):
        for c in range(len(caps)):
            out[c, i] = _capsule_distance(points[i, 0], points[i, 1], points[i, 2], caps[c])
    return out


@numba.njit(cache=True, nogil=True)
def _union_kernel(points: np.ndarray, caps: np.ndarray, k: float) -> np.ndarray:
    """The capsules' distances folded pairwise by a polynomial smooth minimum, per point."""
    out = np.empty(len(points))
    for i in range(len(points)):
        acc = _capsule_distance(points[i, 0], points[i, 1], points[i, 2], caps[0])
        for c in range(1, len(caps)):
            d = _capsule_distance(points[i, 0], points[i, 1], points[i, 2], caps[c])
            h = min(max(0.5 + 0.5 * (d - acc) / k, 0.0), 1.0)
            acc = d * (1 - h) + acc * h - k * h * (1 - h)
        out[i] = acc
    return out


def _table(caps: list[Capsule]) -> np.ndarray:
    return np.array([[*c.a, *c.b, *c.radius_a, *c.radius_b] for c in caps], dtype=np.float64)


def capsule_distances(points: np.ndarray, caps: list[Capsule]) -> np.ndarray:
    """Approximate signed distance of P x 3 points to each capsule -> C x P."""
    return _distances_kernel(np.ascontiguousarray(points, dtype=np.float64), _table(caps))


def skinning_weights(
    vertices: np.ndarray, caps: list[Capsule], n_parts: int
) -> tuple[np.ndarray, np.ndarray]:
    """Top-4 bone indices and weights per vertex, from distance to nearby parts' capsules.

    Only the nearest part and its parent and children may pull a vertex, so an inner-thigh
    vertex never follows the other leg.
    """
    dist = capsule_distances(vertices, caps)
    part_of = np.array([c.part for c in caps])
    part_dist = np.full((n_parts, len(vertices)), np.inf)
    for p in range(n_parts):
        if np.any(part_of == p):
            part_dist[p] = dist[part_of == p].min(axis=0)
    nearest = part_dist.argmin(axis=0)
    parents = np.array(PARENTS)
    allowed = np.zeros((n_parts, len(vertices)), dtype=bool)
    allowed[nearest, np.arange(len(vertices))] = True
    has_parent = parents[nearest] >= 0
    allowed[parents[nearest[has_parent]], np.flatnonzero(has_parent)] = True
    for child, parent in enumerate(PARENTS):
        if parent >= 0:
            allowed[child] |= nearest == parent
    d_min = part_dist.min(axis=0)
    w = np.where(allowed, np.exp(-(part_dist - d_min) / WEIGHT_FALLOFF_M), 0.0)
    order = np.argsort(-w, axis=0, kind="stable")[:4].T  # V x 4
    top = np.take_along_axis(w.T, order, axis=1)
    top[top < 1e-3] = 0.0
    top /= top.sum(axis=1, keepdims=True)
    return order.astype(np.int32), top.astype(np.float32)


def _surface(caps: list[Capsule], voxel: float) -> tuple[np.ndarray, np.ndarray]:
    from skimage.measure import marching_cubes

    axes = grid_axes(caps, voxel)
    verts, faces, _, _ = marching_cubes(surface_field(caps, axes), level=0.0, spacing=(voxel,) * 3)
    return verts + np.array([a[0] for a in axes]), faces


def grid_axes(caps: list[Capsule], voxel: float) -> list[np.ndarray]:
    """The x, y and z coordinates of a voxel grid around all capsules, two voxels to spare."""
    lo = np.min([np.minimum(c.a, c.b) - max(c.radius_a + c.radius_b) for c in caps], axis=0)
    hi = np.max([np.maximum(c.a, c.b) + max(c.radius_a + c.radius_b) for c in caps], axis=0)
    lo, hi = lo - 2 * voxel, hi + 2 * voxel
    return [np.arange(lo[i], hi[i] + voxel, voxel) for i in range(3)]


def voxel_size(shape: BodyShape, resolution: str) -> float:
    """Marching-cubes voxel (metres) of a mesh resolution, scaled with the body's height."""
    return RESOLUTIONS[resolution] * shape.height / 1.75


def whole_grid_field(caps: list[Capsule], axes: list[np.ndarray]) -> np.ndarray:
    """The smooth union at every point of the grid of `axes`: what `surface_field` must match."""
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return union_field(points.reshape(-1, 3), caps).reshape(points.shape[:3])


def union_field(points: np.ndarray, caps: list[Capsule]) -> np.ndarray:
    """The smooth union of the capsules (BLEND_M) at P x 3 points."""
    return _union_kernel(np.ascontiguousarray(points, dtype=np.float64), _table(caps), BLEND_M)


# How fast the field can change, per metre in any direction: the smooth union changes no faster
# than its fastest capsule. Measured: at most 1.03 along all 13 grid directions within 15 cm of
# the surface, on default, 30% heavier and slimmer, 1.2 m and 2.0 m bodies.
FIELD_SLOPE = 1.25
COARSE_STRIDE = 4  # voxels between the points of the coarse grid that says where the surface may pass


def surface_field(caps: list[Capsule], axes: list[np.ndarray]) -> np.ndarray:
    """The smooth union on the grid of `axes`, computed exactly only near the surface.

    Marching cubes reads the grid only at the corners of cubes the surface crosses, and each
    such corner lies within a cube's diagonal of the surface. So the field is taken first on a
    grid COARSE_STRIDE times coarser; a point whose nearest coarse point is so far from zero
    that the point itself cannot come within that diagonal (FIELD_SLOPE bounds how fast the
    field changes) keeps that coarse value, of the right sign and far enough from zero; the
    rest get the exact value. The mesh is the same to the bit as from the whole grid, for a
    fraction of the capsule distances (most of the box is air).
    """
    shape = tuple(len(a) for a in axes)
    voxel = float(axes[0][1] - axes[0][0])
    coarse_at = [np.unique(np.r_[np.arange(0, n, COARSE_STRIDE), n - 1]) for n in shape]
    coarse_points = np.stack(np.meshgrid(*[a[c] for a, c in zip(axes, coarse_at, strict=True)],
                                         indexing="ij"), axis=-1)  # fmt: skip
    coarse = union_field(coarse_points.reshape(-1, 3), caps).reshape(coarse_points.shape[:3])
    # Each grid point's nearest coarse point (at most half a stride away along each axis), and
    # how many voxels away it is.
    index = [np.abs(np.arange(n)[:, None] - c[None, :]).argmin(axis=1)
             for c, n in zip(coarse_at, shape, strict=True)]  # fmt: skip
    gx, gy, gz = (np.arange(n) - c[k] for n, c, k in zip(shape, coarse_at, index, strict=True))
    offset = np.sqrt(gx[:, None, None] ** 2 + gy[None, :, None] ** 2 + gz[None, None, :] ** 2)
    field = coarse[np.ix_(*index)]
    i, j, k = np.nonzero(np.abs(field) <= FIELD_SLOPE * (offset + math.sqrt(3)) * voxel)
    field[i, j, k] = union_field(np.stack([axes[0][i], axes[1][j], axes[2][k]], axis=-1), caps)
    return field


# An automatic start tries 9 body shapes (sizes, then limb lengths): the cache holds several
# starts' worth, so starting again on the same view (a reset, the other tracker of a comparison)
# builds none. A tracking mesh is ~100 kB, a display mesh ~1 MB.
@lru_cache(maxsize=64)
def _cached_mesh(shape_json: str, resolution: str, target: int) -> SkinnedMesh:
    import fast_simplification
    import trimesh

    shape = BodyShape.from_json(shape_json)
    skeleton = build_skeleton(shape)
    caps = body_capsules(shape, skeleton)
    verts, faces = _surface(caps, voxel_size(shape, resolution))
    if len(faces) > target:
        verts, faces = fast_simplification.simplify(
            verts.astype(np.float32), faces.astype(np.int32), target_reduction=1 - target / len(faces)
        )
    mesh = trimesh.Trimesh(verts, faces, process=True)
    mesh.fix_normals()
    # Keep only the largest closed piece (decimation can leave specks).
    pieces = mesh.split(only_watertight=False)
    mesh = max(pieces, key=lambda m: len(m.faces))
    indices, weights = skinning_weights(np.asarray(mesh.vertices), caps, len(PARENTS))
    return SkinnedMesh(
        rest_vertices=np.asarray(mesh.vertices, dtype=np.float32),
        faces=np.asarray(mesh.faces, dtype=np.int32),
        bone_indices=indices,
        bone_weights=weights,
    )


def clear_mesh_cache() -> None:
    """Forget every built mesh: benchmarks time each configuration's start from scratch."""
    _cached_mesh.cache_clear()


def build_mesh(shape: BodyShape, resolution: str = "tracking", faces: int | None = None) -> SkinnedMesh:
    """The skinned body surface at "tracking" (<= ~3,000 triangles) or "display" resolution,
    or simplified to about `faces` triangles.

    Cached per measurements, since generating one takes a second or more.
    """
    if resolution not in RESOLUTIONS:
        raise ValueError(f"mesh resolution must be one of {sorted(RESOLUTIONS)}, got {resolution!r}")
    if faces is not None and faces < 100:
        raise ValueError(f"a body mesh needs at least 100 triangles, got {faces}")
    return _cached_mesh(shape.to_json(), resolution, TARGET_FACES[resolution] if faces is None else faces)
