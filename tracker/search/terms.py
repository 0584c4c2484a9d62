"""The solver's objective terms as numba kernels: residual rows and their Jacobian rows.

Each kernel fills one residual r_i and one row dr_i/dtheta (45 freedoms) per measurement, from a
pose posed once by tracker.model.kinematics.pose_chain, and zeroes the row first, so the buffers
are reused between evaluations without clearing; a row whose measurement owes nothing is zero
(free space lists the rows it wrote instead). The solver weighs and sums them
(tracker.search.solver). Kept apart so that each term's Jacobian can be held to finite
differences on its own.

- `data_rows`: a subject point to the surface of its nearest capsule (signed distance; the
  capsule's taper counted exactly). (Keeping to capsules whose near side faces the camera was
  tried: on the bundled walk P@10cm fell from 0.985 to 0.912.)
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


@numba.njit(cache=True, fastmath=True)
def data_rows(points, cap_part, cap_ends, cap_radii, rot, pos, origins, axes, pivots, moves, r_out, j_out):
    """Per point (N, 3): signed distance to its nearest capsule's surface in r_out (N,), its row in
    j_out (N, D); returns the capsule each point went to (N,), -1 for none."""
    n_caps = len(cap_part)
    a_w = np.empty((n_caps, 3))
    ab_w = np.empty((n_caps, 3))
    inv_len2 = np.empty(n_caps)
    for c in range(n_caps):
        a_w[c] = posed_point(cap_ends[c, 0], cap_part[c], rot, pos, origins)
        ab_w[c] = posed_point(cap_ends[c, 1], cap_part[c], rot, pos, origins) - a_w[c]
        inv_len2[c] = 1.0 / max(ab_w[c] @ ab_w[c], 1e-12)
    nearest = np.full(len(points), -1, dtype=np.int64)
    n_dof = j_out.shape[1]
    for i in range(len(points)):
        r_out[i] = 0.0
        j_out[i, :] = 0.0
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        best, best_c, best_s = np.inf, -1, 0.0
        for c in range(n_caps):
            q0, q1, q2 = p0 - a_w[c, 0], p1 - a_w[c, 1], p2 - a_w[c, 2]
            s = (q0 * ab_w[c, 0] + q1 * ab_w[c, 1] + q2 * ab_w[c, 2]) * inv_len2[c]
            s = min(max(s, 0.0), 1.0)
            g0, g1, g2 = q0 - s * ab_w[c, 0], q1 - s * ab_w[c, 1], q2 - s * ab_w[c, 2]
            radius = cap_radii[c, 0] + s * (cap_radii[c, 1] - cap_radii[c, 0])
            sd = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2) - radius
            if sd < best:
                best, best_c, best_s = sd, c, s
        c, s = best_c, best_s
        a0, a1, a2 = a_w[c, 0], a_w[c, 1], a_w[c, 2]
        e0, e1, e2 = ab_w[c, 0], ab_w[c, 1], ab_w[c, 2]
        g0, g1, g2 = p0 - a0 - s * e0, p1 - a1 - s * e1, p2 - a2 - s * e2
        gap = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if gap < 1e-9:
            continue
        n0, n1, n2 = g0 / gap, g1 / gap, g2 / gap
        nearest[i] = c
        r_out[i] = best
        taper = cap_radii[c, 1] - cap_radii[c, 0]
        interior = 0.0 < s < 1.0
        part = cap_part[c]
        b0, b1, b2 = a0 + e0, a1 + e1, a2 + e2
        for d in range(n_dof):
            if not moves[part, d]:
                continue
            # n . v(centre), v linear along the axis: (1 - s) n . v(a) + s n . v(b)
            nva = _velocity_dot(n0, n1, n2, a0, a1, a2, d, axes, pivots)
            nvb = _velocity_dot(n0, n1, n2, b0, b1, b2, d, axes, pivots)
            row = -((1.0 - s) * nva + s * nvb)
            if interior and taper != 0.0:
                # ds = (-(v(a) . ab) + (p - a) . dab) / L^2 - 2 s (ab . dab) / L^2, dab = v(b) - v(a)
                eva = _velocity_dot(e0, e1, e2, a0, a1, a2, d, axes, pivots)
                evb = _velocity_dot(e0, e1, e2, b0, b1, b2, d, axes, pivots)
                q0, q1, q2 = p0 - a0, p1 - a1, p2 - a2
                qva = _velocity_dot(q0, q1, q2, a0, a1, a2, d, axes, pivots)
                qvb = _velocity_dot(q0, q1, q2, b0, b1, b2, d, axes, pivots)
                ds = (-eva + (qvb - qva) - 2.0 * s * (evb - eva)) * inv_len2[c]
                row -= taper * ds
            j_out[i, d] = row
    return nearest


@numba.njit(cache=True)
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


@numba.njit(cache=True)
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


@numba.njit(cache=True)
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


@numba.njit(cache=True, fastmath=True)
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


@numba.njit(cache=True)
def symmetrise(hessian):
    """Copy the upper triangle `accumulate` fills into the lower one."""
    n = hessian.shape[0]
    for x in range(n):
        for y in range(x + 1, n):
            hessian[y, x] = hessian[x, y]
