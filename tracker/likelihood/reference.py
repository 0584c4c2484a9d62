"""Reference depth renderer: a plain numpy z-buffer, slow and obviously right.

Tests hold the GL renderer to it. Per triangle: clip against the near plane in 3-D, project,
take the bounding box of the pixel centres it may cover, test each centre with screen-space
barycentrics (inclusive: a centre exactly on an edge counts; GL's top-left rule differs only
on such measure-zero centres), and take the depth of the triangle's plane along that pixel's
ray: 1/z interpolated with the screen barycentrics. Depths beyond `far` are dropped, the
nearest surface wins. No back-face culling, so the mesh's winding cannot change the result.
"""

from __future__ import annotations

import numpy as np

from tracker.io.recording import Intrinsics
from tracker.likelihood.render import FAR_M, NEAR_M, DepthRenderer, pixel_errors
from tracker.model.skin import skin_vertices


def _clip_near(tri: np.ndarray, near: float) -> list[np.ndarray]:
    """The parts of a 3 x 3 triangle with z >= near, as triangles (Sutherland-Hodgman)."""
    z = tri[:, 2]
    if np.all(z >= near):
        return [tri]
    poly = []
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        if a[2] >= near:
            poly.append(a)
        if (a[2] >= near) != (b[2] >= near):
            s = (near - a[2]) / (b[2] - a[2])
            poly.append(a + s * (b - a))
    return [np.stack([poly[0], poly[k], poly[k + 1]]) for k in range(1, len(poly) - 1)]


def _draw(zbuf: np.ndarray, camera: Intrinsics, tri: np.ndarray) -> None:
    """Z-buffer one 3 x 3 camera-frame triangle with all z >= near into zbuf (H, W)."""
    z = tri[:, 2]
    u = camera.fx * tri[:, 0] / z + camera.cx
    v = camera.fy * tri[:, 1] / z + camera.cy
    u0, u1 = max(int(np.ceil(u.min())), 0), min(int(np.floor(u.max())), camera.width - 1)
    v0, v1 = max(int(np.ceil(v.min())), 0), min(int(np.floor(v.max())), camera.height - 1)
    if u0 > u1 or v0 > v1:
        return
    area = (u[1] - u[0]) * (v[2] - v[0]) - (u[2] - u[0]) * (v[1] - v[0])
    if area == 0:
        return
    pu, pv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    # Barycentric weight of vertex i: signed area of the sub-triangle opposite it.
    lam = [
        ((u[j] - pu) * (v[k] - pv) - (u[k] - pu) * (v[j] - pv)) / area
        for j, k in ((1, 2), (2, 0), (0, 1))
    ]
    inside = (lam[0] >= 0) & (lam[1] >= 0) & (lam[2] >= 0)
    inv_z = lam[0] / z[0] + lam[1] / z[1] + lam[2] / z[2]
    with np.errstate(divide="ignore"):
        depth = np.where(inside, 1.0 / inv_z, np.inf)
    depth[depth > FAR_M] = np.inf
    window = zbuf[v0 : v1 + 1, u0 : u1 + 1]
    np.minimum(window, depth, out=window)


def rasterise_depth(camera: Intrinsics, triangles: np.ndarray) -> np.ndarray:
    """(F, 3, 3) camera-frame triangles -> (H, W) float32 depth z, metres, 0 = nothing."""
    zbuf = np.full((camera.height, camera.width), np.inf)
    for tri in np.asarray(triangles, dtype=np.float64):
        for part in _clip_near(tri, NEAR_M):
            _draw(zbuf, camera, part)
    return np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)


class RefDepthRenderer(DepthRenderer):
    """DepthRenderer in numpy: skin with `skin_vertices`, rasterise, `pixel_errors`."""

    def render_depth(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=False)
        out = np.zeros((len(m), self.camera.height, self.camera.width), np.float32)
        for i, posed in enumerate(skin_vertices(self.mesh, m)):
            out[i] = rasterise_depth(self.camera, posed[self.mesh.faces])
        return out

    def errors(self, skin_matrices: np.ndarray) -> np.ndarray:
        depth = self.render_depth(self._checked(skin_matrices, need_observation=True))
        return pixel_errors(depth, self.observation, self.error_model, self.surface).sum(axis=(1, 2))

    def close(self) -> None:
        """Nothing to release."""
