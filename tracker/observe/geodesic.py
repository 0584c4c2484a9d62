"""Shortest paths over the subject's surface, on the image grid itself (numba kernels).

The surface graph joins each subject pixel to its eight neighbours where their depths differ by
less than a jump; an edge is the 3-D distance between the two points. Walking the grid directly
needs no sparse matrix: building one and handing it to a general graph library (which validates
and converts it again on every call) cost a detection more than the search itself, six to eight
times over a frame's extrema.

Nodes are the mask's pixels in row-major order (`index`: (H, W) node or -1; `rows`, `cols`: (N,)).
"""

from __future__ import annotations

import heapq

import numba
import numpy as np

_STEPS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], np.int64)
NO_PREDECESSOR = -9999


@numba.njit(cache=True, inline="always")
def _joined(z, jump, r0, c0, r1, c1):
    return abs(z[r0, c0] - z[r1, c1]) < jump


@numba.njit(cache=True, inline="always")
def _length(xs, ys, z, r0, c0, r1, c1):
    """An edge's length as the float32 points give it, in float64 (a zero would be no edge)."""
    dx, dy, dz = xs[r0, c0] - xs[r1, c1], ys[r0, c0] - ys[r1, c1], z[r0, c0] - z[r1, c1]
    return np.float64(np.sqrt(dx * dx + dy * dy + dz * dz)) + 1e-6


@numba.njit(cache=True, inline="always")
def _neighbour(index, z, jump, r, c, k):
    """The node of pixel (r, c)'s k-th neighbour where the surface joins them, else -1."""
    h, w = index.shape
    rr, cc = r + _STEPS[k, 0], c + _STEPS[k, 1]
    if rr < 0 or rr >= h or cc < 0 or cc >= w:
        return -1
    other = index[rr, cc]
    if other < 0 or not _joined(z, jump, r, c, rr, cc):
        return -1
    return other


@numba.njit(cache=True, nogil=True)
def components(index, rows, cols, z, jump):
    """(N,) the connected piece of every node, numbered from 0 in order of each piece's first node."""
    n = len(rows)
    label = np.full(n, -1, np.int64)
    stack = np.empty(n, np.int64)
    count = 0
    for seed in range(n):
        if label[seed] >= 0:
            continue
        label[seed] = count
        top = 0
        stack[top] = seed
        top += 1
        while top:
            top -= 1
            node = stack[top]
            for k in range(8):
                other = _neighbour(index, z, jump, rows[node], cols[node], k)
                if other < 0 or label[other] >= 0:
                    continue
                label[other] = count
                stack[top] = other
                top += 1
        count += 1
    return label


@numba.njit(cache=True, nogil=True)
def spread_from(source, index, rows, cols, xs, ys, z, jump, dist, pred):
    """Dijkstra from `source`, in place over `dist` (N,) and `pred` (N,): a node's distance and
    predecessor change only where the source is nearer than what `dist` holds (all inf: a plain
    single-source search; the distances to earlier sources: their minimum, as when the
    search from a new source is cut at the farthest distance held and merged where better)."""
    dist[source] = 0.0
    pred[source] = NO_PREDECESSOR
    heap = [(0.0, source)]
    while heap:
        d, node = heapq.heappop(heap)
        if d > dist[node]:
            continue
        r, c = rows[node], cols[node]
        for k in range(8):
            other = _neighbour(index, z, jump, r, c, k)
            if other < 0:
                continue
            nd = d + _length(xs, ys, z, r, c, rows[other], cols[other])
            if nd < dist[other]:
                dist[other] = nd
                pred[other] = node
                heapq.heappush(heap, (nd, other))
