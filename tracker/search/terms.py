"""The solver's objective terms as numba kernels: residual rows and their Jacobian rows.

Each kernel fills one residual r_i and one row dr_i/dtheta (45 freedoms) per measurement, from a
pose posed once by tracker.model.kinematics.pose_chain, and zeroes the row first, so the buffers
are reused between evaluations without clearing; a row whose measurement owes nothing is zero
(free space lists the rows it wrote instead). The solver weighs and sums them
(tracker.search.solver). Kept apart so that each term's Jacobian can be held to finite
differences on its own.

- `skin_posed` and `data_rows`: the tracking mesh the renderer draws, posed by the same blend of
  parts, and each subject point's distance along the normal of its nearest vertex (a grid search).
  (Against one capsule per part instead, the objective's minimum lay 17 mm per joint from the true
  pose on a noise-free frame of the true body, 3.6 mm against the mesh; keeping to capsules whose
  near side faces the camera was also tried: on the bundled walk P@10cm fell from 0.985 to 0.912.)
- `free_space_rows`: a camera-facing sample of the body's surface that the sensor saw through:
  landing where nothing of the subject is, further than a tolerance from it, it is pulled sideways
  to the nearest subject pixel (two rows: its offset from that pixel's ray at its own depth, less
  the tolerance: the proxy's round ends reach a little beyond the mesh); in front of the subject's measured
  depth by more than a margin, pushed back to it (one row). Behind a measured surface (hidden), on
  an unmeasured pixel by the subject or out of view (unknown), nothing is owed.
- `collision_rows`: two capsules closer than a share of their radii (a limb in the torso, the legs
  in each other): the depth of the overlap.
"""

from __future__ import annotations

import numba
import numpy as np

from tracker.model.kinematics import point_velocity, posed_point


@numba.njit(cache=True, inline="always")
def _velocity_dot(n0, n1, n2, x0, x1, x2, d, axes, pivots):
    """n . dx/dtheta_d for the point x, without allocating (the kernels' inner loop)."""
    a0, a1, a2 = axes[d, 0], axes[d, 1], axes[d, 2]
    if d < 3:
        return n0 * a0 + n1 * a1 + n2 * a2
    r0, r1, r2 = x0 - pivots[d, 0], x1 - pivots[d, 1], x2 - pivots[d, 2]
    return n0 * (a1 * r2 - a2 * r1) + n1 * (a2 * r0 - a0 * r2) + n2 * (a0 * r1 - a1 * r0)


@numba.njit(cache=True, inline="always")
def _carried(rest, i, b, rot, pos, origins):
    """Rest-pose point `rest[i]` carried by part b into the camera frame, as three scalars."""
    m, t, o = rot[b], pos[b], origins[b]
    l0, l1, l2 = rest[i, 0] - o[0], rest[i, 1] - o[1], rest[i, 2] - o[2]
    return (m[0, 0] * l0 + m[0, 1] * l1 + m[0, 2] * l2 + t[0],
            m[1, 0] * l0 + m[1, 1] * l1 + m[1, 2] * l2 + t[1],
            m[2, 0] * l0 + m[2, 1] * l1 + m[2, 2] * l2 + t[2])  # fmt: skip


@numba.njit(cache=True, nogil=True)
def skin_posed(rest, bones, weights, faces, rot, pos, origins, verts_out, normals_out):
    """The tracking mesh posed by linear-blend skinning (V, 3) in verts_out, with its area-weighted
    unit vertex normals in normals_out: the surface the renderer draws, for the data term."""
    for i in range(len(rest)):
        x0 = x1 = x2 = 0.0
        for s in range(bones.shape[1]):
            w = weights[i, s]
            if w == 0.0:
                continue
            y0, y1, y2 = _carried(rest, i, bones[i, s], rot, pos, origins)
            x0 += w * y0
            x1 += w * y1
            x2 += w * y2
        verts_out[i, 0], verts_out[i, 1], verts_out[i, 2] = x0, x1, x2
    normals_out[:] = 0.0
    for f in range(len(faces)):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        va, vb, vc = verts_out[a], verts_out[b], verts_out[c]
        u0, u1, u2 = vb[0] - va[0], vb[1] - va[1], vb[2] - va[2]
        v0, v1, v2 = vc[0] - va[0], vc[1] - va[1], vc[2] - va[2]
        n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        for k in (a, b, c):
            normals_out[k, 0] += n0
            normals_out[k, 1] += n1
            normals_out[k, 2] += n2
    for i in range(len(rest)):
        n = np.sqrt(normals_out[i, 0] ** 2 + normals_out[i, 1] ** 2 + normals_out[i, 2] ** 2)
        if n > 1e-12:
            normals_out[i, 0] /= n
            normals_out[i, 1] /= n
            normals_out[i, 2] /= n


@numba.njit(cache=True, nogil=True)
def _nearest_vertices(points, verts, cell_m):
    """Each point's nearest vertex (N,), by a uniform grid of `cell_m` cells over the vertices,
    searched ring by ring until no nearer vertex can be left."""
    lo = np.empty(3)
    dims = np.empty(3, np.int64)
    for k in range(3):
        lo[k] = verts[:, k].min()
        dims[k] = int((verts[:, k].max() - lo[k]) / cell_m) + 1
    n_cells = dims[0] * dims[1] * dims[2]
    cell_of = np.empty(len(verts), np.int64)
    counts = np.zeros(n_cells + 1, np.int64)
    for i in range(len(verts)):
        cx = int((verts[i, 0] - lo[0]) / cell_m)
        cy = int((verts[i, 1] - lo[1]) / cell_m)
        cz = int((verts[i, 2] - lo[2]) / cell_m)
        cell_of[i] = (cx * dims[1] + cy) * dims[2] + cz
        counts[cell_of[i] + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    order = np.empty(len(verts), np.int64)
    for i in range(len(verts)):
        order[fill[cell_of[i]]] = i
        fill[cell_of[i]] += 1
    nearest = np.empty(len(points), np.int64)
    for p in range(len(points)):
        p0, p1, p2 = points[p, 0], points[p, 1], points[p, 2]
        c0 = int(np.floor((p0 - lo[0]) / cell_m))
        c1 = int(np.floor((p1 - lo[1]) / cell_m))
        c2 = int(np.floor((p2 - lo[2]) / cell_m))
        best, best_i = np.inf, -1
        ring = 0
        while True:
            for cx in range(max(c0 - ring, 0), min(c0 + ring, dims[0] - 1) + 1):
                for cy in range(max(c1 - ring, 0), min(c1 + ring, dims[1] - 1) + 1):
                    for cz in range(max(c2 - ring, 0), min(c2 + ring, dims[2] - 1) + 1):
                        if max(abs(cx - c0), abs(cy - c1), abs(cz - c2)) != ring:
                            continue
                        cell = (cx * dims[1] + cy) * dims[2] + cz
                        for q in range(starts[cell], starts[cell + 1]):
                            i = order[q]
                            d = (p0 - verts[i, 0]) ** 2 + (p1 - verts[i, 1]) ** 2 + (p2 - verts[i, 2]) ** 2
                            if d < best:
                                best, best_i = d, i
            # Any vertex not yet seen lies beyond the searched cube's nearest face that has cells
            # beyond it.
            bound = np.inf
            for k, ck, pk in ((0, c0, p0), (1, c1, p1), (2, c2, p2)):
                if ck - ring > 0:
                    bound = min(bound, pk - (lo[k] + (ck - ring) * cell_m))
                if ck + ring < dims[k] - 1:
                    bound = min(bound, lo[k] + (ck + ring + 1) * cell_m - pk)
            if bound == np.inf or (best_i >= 0 and best <= bound * bound):
                break
            ring += 1
        nearest[p] = best_i
    return nearest


@numba.njit(cache=True, nogil=True, fastmath=True)
def data_rows(points, rest, bones, weights, verts, normals, rot, pos, origins, axes, pivots, moves,
              cell_m, r_out, j_out):  # fmt: skip
    """Per point (N, 3): its distance along the normal of its nearest vertex of the posed mesh
    (`skin_posed`) in r_out (N,), the row in j_out (N, D): the vertex's motion blended as its
    position is, its normal turned with the same blend of parts (exact where the vertex and its
    neighbours ride one part; near a joint, where blending also bends the surface, close).
    Returns each point's vertex (N,)."""
    nearest = _nearest_vertices(points, verts, cell_m)
    n_dof = j_out.shape[1]
    for p in range(len(points)):
        j_out[p, :] = 0.0
        i = nearest[p]
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        q0, q1, q2 = points[p, 0] - verts[i, 0], points[p, 1] - verts[i, 1], points[p, 2] - verts[i, 2]
        r_out[p] = n0 * q0 + n1 * q1 + n2 * q2
        c0, c1, c2 = n1 * q2 - n2 * q1, n2 * q0 - n0 * q2, n0 * q1 - n1 * q0  # n x (p - v)
        for s in range(bones.shape[1]):
            w = weights[i, s]
            if w == 0.0:
                continue
            b = bones[i, s]
            x0, x1, x2 = _carried(rest, i, b, rot, pos, origins)
            for d in range(n_dof):
                if moves[b, d]:
                    j_out[p, d] -= w * _velocity_dot(n0, n1, n2, x0, x1, x2, d, axes, pivots)
                    if d >= 3:  # the normal turns with the part: (a x n) . (p - v)
                        j_out[p, d] += w * (axes[d, 0] * c0 + axes[d, 1] * c1 + axes[d, 2] * c2)
    return nearest


@numba.njit(cache=True, nogil=True)
def free_space_rows(samples, normals, sample_part, rot, pos, origins, axes, pivots, moves, depth,
                    subject, unknown, near, fx, fy, cx, cy, margin, tolerance, r_out, j_out,
                    rows_out):  # fmt: skip
    """Per surface sample (S, 3 rest-pose points and outward normals on `sample_part`): rows 2s and
    2s + 1 of r_out (2S,) and j_out (2S, D). `depth` (H, W) metres, 0 where unmeasured; `subject`
    and `unknown` (H, W) bool; `near` (H, W, 2) the (u, v) of each pixel's nearest subject pixel.
    The rows written are listed in rows_out; returns how many."""
    height, width = depth.shape
    n_dof = j_out.shape[1]
    written = 0
    for k in range(len(samples)):
        part = sample_part[k]
        m, t, o = rot[part], pos[part], origins[part]
        l0, l1, l2 = samples[k, 0] - o[0], samples[k, 1] - o[1], samples[k, 2] - o[2]
        x0 = m[0, 0] * l0 + m[0, 1] * l1 + m[0, 2] * l2 + t[0]
        x1 = m[1, 0] * l0 + m[1, 1] * l1 + m[1, 2] * l2 + t[1]
        x2 = m[2, 0] * l0 + m[2, 1] * l1 + m[2, 2] * l2 + t[2]
        nv = normals[k]
        facing = ((m[0, 0] * nv[0] + m[0, 1] * nv[1] + m[0, 2] * nv[2]) * x0
                  + (m[1, 0] * nv[0] + m[1, 1] * nv[1] + m[1, 2] * nv[2]) * x1
                  + (m[2, 0] * nv[0] + m[2, 1] * nv[1] + m[2, 2] * nv[2]) * x2)  # fmt: skip
        if x2 < 0.05 or facing >= 0.0:  # behind the camera, or facing away from it
            continue
        iu = int(np.floor(fx * x0 / x2 + cx + 0.5))
        iv = int(np.floor(fy * x1 / x2 + cy + 0.5))
        if not (0 <= iu < width and 0 <= iv < height):  # out of view: nothing is known there
            continue
        if subject[iv, iu]:
            front = depth[iv, iu] - margin
            if x2 >= front:
                continue
            row = 2 * k
            j_out[row, :] = 0.0
            r_out[row] = x2 - front
            for d in range(n_dof):
                if moves[part, d]:
                    j_out[row, d] = _velocity_dot(0.0, 0.0, 1.0, x0, x1, x2, d, axes, pivots)
            rows_out[written] = row
            written += 1
            continue
        if unknown[iv, iu] or (depth[iv, iu] > 0.0 and x2 >= depth[iv, iu] - margin):
            continue
        ru, rv = (near[iv, iu, 0] - cx) / fx, (near[iv, iu, 1] - cy) / fy  # the target pixel's ray
        o0, o1 = x0 - ru * x2, x1 - rv * x2  # the offset from that ray at the sample's depth
        gap = np.sqrt(o0 * o0 + o1 * o1)
        if gap <= tolerance:
            continue
        # Owed: the offset less the tolerance, r = o (1 - t / |o|); dr = do - t / |o| (do - u (u . do)).
        u0, u1 = o0 / gap, o1 / gap
        shrink = tolerance / gap
        j_out[2 * k, :] = 0.0
        j_out[2 * k + 1, :] = 0.0
        r_out[2 * k] = o0 * (1.0 - shrink)
        r_out[2 * k + 1] = o1 * (1.0 - shrink)
        for d in range(n_dof):
            if moves[part, d]:
                do0 = _velocity_dot(1.0, 0.0, -ru, x0, x1, x2, d, axes, pivots)
                do1 = _velocity_dot(0.0, 1.0, -rv, x0, x1, x2, d, axes, pivots)
                along = u0 * do0 + u1 * do1
                j_out[2 * k, d] = do0 - shrink * (do0 - u0 * along)
                j_out[2 * k + 1, d] = do1 - shrink * (do1 - u1 * along)
        rows_out[written] = 2 * k
        rows_out[written + 1] = 2 * k + 1
        written += 2
    return written


@numba.njit(cache=True, nogil=True)
def _segments_closest(p1, q1, p2, q2):
    """Parameters (s, t) of the closest points of segments p1-q1 and p2-q2 (Ericson, 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    if a <= 1e-12 and e <= 1e-12:  # two points
        return 0.0, 0.0
    if a <= 1e-12:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1 @ r
    if e <= 1e-12:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d1 @ d2
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-12 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return s, t


@numba.njit(cache=True, nogil=True)
def collision_rows(pairs, share, cap_part, cap_ends, cap_radii, rot, pos, origins, axes, pivots, moves,
                   r_out, j_out):  # fmt: skip
    """Per capsule pair (P, 2): how far they overlap beyond `share` of their mean radii summed, in
    r_out (P,) (0 and a zero row where they do not), its row in j_out (P, D)."""
    n_dof = j_out.shape[1]
    for k in range(len(pairs)):
        r_out[k] = 0.0
        j_out[k, :] = 0.0
        c1, c2 = pairs[k, 0], pairs[k, 1]
        k1, k2 = cap_part[c1], cap_part[c2]
        p1 = posed_point(cap_ends[c1, 0], k1, rot, pos, origins)
        q1 = posed_point(cap_ends[c1, 1], k1, rot, pos, origins)
        p2 = posed_point(cap_ends[c2, 0], k2, rot, pos, origins)
        q2 = posed_point(cap_ends[c2, 1], k2, rot, pos, origins)
        s, t = _segments_closest(p1, q1, p2, q2)
        x1, x2 = p1 + s * (q1 - p1), p2 + t * (q2 - p2)
        g = x1 - x2
        dist = np.sqrt(g @ g)
        reach = share * 0.5 * (cap_radii[c1, 0] + cap_radii[c1, 1] + cap_radii[c2, 0] + cap_radii[c2, 1])
        if dist >= reach or dist < 1e-9:
            continue
        normal = g / dist
        r_out[k] = reach - dist
        for d in range(n_dof):
            v = np.zeros(3)
            if moves[k1, d]:
                v += point_velocity(x1, d, axes, pivots)
            if moves[k2, d]:
                v -= point_velocity(x2, d, axes, pivots)
            j_out[k, d] = -(normal @ v)


@numba.njit(cache=True, nogil=True, fastmath=True)
def accumulate(r, j, weight, delta, hessian, gradient):
    """Add rows (M,) r and (M, D) j, each costing `weight` (M,) per nat, to the normal equations
    (hessian (D, D), gradient (D,), in place); returns their cost. Huber with `delta` > 0: r^2 / 2
    delta inside, |r| - delta / 2 beyond, reweighted by 1 / max(|r|, delta); plain r^2 with
    delta = 0. Only a row's nonzero columns are visited (a hand's row has 20 of 45)."""
    n_dof = j.shape[1]
    cols = np.empty(n_dof, dtype=np.int64)
    cost = 0.0
    for i in range(len(r)):
        a = abs(r[i])
        if delta > 0.0:
            if a <= delta:
                cost += weight[i] * 0.5 * r[i] * r[i] / delta
            else:
                cost += weight[i] * (a - 0.5 * delta)
            w = weight[i] / max(a, delta)
        else:
            cost += weight[i] * r[i] * r[i]
            w = 2.0 * weight[i]
        m = 0
        for d in range(n_dof):
            if j[i, d] != 0.0:
                cols[m] = d
                m += 1
        for x in range(m):
            cx = cols[x]
            wjx = w * j[i, cx]
            gradient[cx] += wjx * r[i]
            for y in range(x, m):
                hessian[cx, cols[y]] += wjx * j[i, cols[y]]
    return cost


@numba.njit(cache=True, nogil=True)
def symmetrise(hessian):
    """Copy the upper triangle `accumulate` fills into the lower one."""
    n = hessian.shape[0]
    for x in range(n):
        for y in range(x + 1, n):
            hessian[y, x] = hessian[x, y]
