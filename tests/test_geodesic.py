"""The surface graph's kernels against a general graph library on the same graph."""

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from tracker.observe.geodesic import NO_PREDECESSOR, components, spread_from

JUMP = 0.05


def surface(seed: int) -> tuple[np.ndarray, ...]:
    """A bumpy blob with holes and a depth step across it: several pieces, edges cut by the step."""
    rng = np.random.default_rng(seed)
    h, w = 40, 50
    vs, us = np.mgrid[0:h, 0:w]
    mask = ((us - 25) / 22.0) ** 2 + ((vs - 20) / 18.0) ** 2 < 1.0
    mask &= rng.random((h, w)) > 0.15
    z = (2.0 + 0.01 * rng.standard_normal((h, w)) + 0.3 * (us > 30)).astype(np.float32)
    z = np.where(mask, z, np.float32(0))
    xs = (z * (us - 25) / 150.0).astype(np.float32)
    ys = (z * (vs - 20) / 150.0).astype(np.float32)
    index = np.full((h, w), -1, np.int64)
    index[mask] = np.arange(int(mask.sum()))
    rows, cols = (a.astype(np.int64) for a in np.nonzero(mask))
    return mask, xs, ys, z, index, rows, cols


def library_graph(mask, xs, ys, z, index) -> csr_matrix:
    h, w = z.shape
    src, dst, weight = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = np.s_[0 : h - dy, max(0, -dx) : w - max(0, dx)]
        b = np.s_[dy:h, max(0, dx) : w - max(0, -dx)]
        ok = mask[a] & mask[b] & (np.abs(z[a] - z[b]) < JUMP)
        d = np.sqrt((xs[a] - xs[b])[ok] ** 2 + (ys[a] - ys[b])[ok] ** 2 + (z[a] - z[b])[ok] ** 2)
        src.append(index[a][ok])
        dst.append(index[b][ok])
        weight.append(d.astype(np.float64) + 1e-6)
    n = int(mask.sum())
    return csr_matrix((np.concatenate(weight), (np.concatenate(src), np.concatenate(dst))), shape=(n, n))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pieces_and_distances_match_the_library(seed: int) -> None:
    mask, xs, ys, z, index, rows, cols = surface(seed)
    graph = library_graph(mask, xs, ys, z, index)
    n_pieces, expected = connected_components(graph, directed=False)
    got = components(index, rows, cols, z, JUMP)
    assert n_pieces > 1 and got.max() + 1 == n_pieces
    assert np.array_equal(got, expected)

    n = len(rows)
    dist, pred = np.full(n, np.inf), np.full(n, NO_PREDECESSOR, np.int64)
    sources = [0, n // 2, n - 1]
    spread_from(sources[0], index, rows, cols, xs, ys, z, JUMP, dist, pred)
    reference = dijkstra(graph, directed=False, indices=sources[0])
    assert np.allclose(dist, reference, rtol=0, atol=1e-9, equal_nan=False)
    assert np.array_equal(np.isinf(dist), np.isinf(reference))
    # Later sources: the running minimum, with predecessors that walk back to the nearest source.
    for s in sources[1:]:
        spread_from(s, index, rows, cols, xs, ys, z, JUMP, dist, pred)
        reference = np.minimum(reference, dijkstra(graph, directed=False, indices=s))
        assert np.allclose(dist, reference, rtol=0, atol=1e-9)
    for node in np.flatnonzero(np.isfinite(dist))[::7]:
        steps = 0
        while pred[node] != NO_PREDECESSOR:
            parent = int(pred[node])
            assert dist[parent] < dist[node] and graph[min(node, parent), max(node, parent)] + \
                graph[max(node, parent), min(node, parent)] > 0
            node, steps = parent, steps + 1
        assert node in sources and dist[node] == 0.0
