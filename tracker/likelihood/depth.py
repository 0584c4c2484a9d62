"""Depth likelihood log P(z | X): render the body in each candidate pose and compare.

Pixels are independent given the pose. Each contributes a truncated absolute error (so a few
wild pixels cannot dominate), smoothed by letting the ray hit a neighbouring rendered pixel,
and both kinds of mismatch count: body drawn where the sensor sees no subject, and subject
pixels the body leaves uncovered. With scale b, log P = -sum(error) / b (a truncated Laplace).
"""

from __future__ import annotations

import cv2
import numpy as np

from tracker.io.recording import Intrinsics
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import DepthRenderer, ErrorModel, pixel_errors
from tracker.model.skin import SkinnedMesh
from tracker.params import LikelihoodParams


class DepthLikelihood:
    """Scores batches of poses against one frame's subject depth, on the chosen renderer."""

    def __init__(self, intrinsics: Intrinsics, params: LikelihoodParams, backend: str = "gl",
                 batch: int = 256, processes: int = 1) -> None:
        self.params = params
        k = params.downsample
        self.intrinsics = intrinsics.scaled(1.0 / k) if k > 1 else intrinsics
        self.error_model = ErrorModel(truncation_m=params.truncation_m, window=params.window,
                                      contact_m=params.contact_m)
        self.renderer: DepthRenderer = make_renderer(self.intrinsics, self.error_model, backend, batch,
                                                     crop=params.crop, processes=processes)
        self.subject_pixels = 0
        self.evaluated = 0  # hypotheses scored, and in how many calls (batches), so far
        self.calls = 0
        self._residual: tuple[bytes, np.ndarray, np.ndarray] | None = None  # the last pose's

    def set_mesh(self, mesh: SkinnedMesh) -> None:
        self.renderer.set_mesh(mesh)
        self._residual = None

    def set_frame(self, subject_depth: np.ndarray, surface: np.ndarray | None = None) -> None:
        """The measured subject depth (metres, 0 elsewhere) at full resolution, and what may hide
        the body where the subject is not (see ErrorModel; None: nothing)."""
        z = subject_depth.astype(np.float32)
        hide = None if surface is None else surface.astype(np.float32)
        if self.params.downsample > 1:
            size = (self.intrinsics.width, self.intrinsics.height)
            z = cv2.resize(z, size, interpolation=cv2.INTER_NEAREST)
            hide = None if hide is None else cv2.resize(hide, size, interpolation=cv2.INTER_NEAREST)
        self.subject = z
        self._residual = None
        self.subject_pixels = int(np.count_nonzero(z))
        self.renderer.set_observation(z, hide)

    def errors(self, skin_matrices: np.ndarray, base: np.ndarray | None = None,
               moving: frozenset[int] | None = None) -> np.ndarray:
        """Summed per-pixel errors (metres) of N poses; poses that differ from the `base` skin
        matrices only in the `moving` parts can say so, and the renderer draws the rest once."""
        self.evaluated += len(skin_matrices)
        self.calls += 1
        if base is not None and moving is not None:
            return self.renderer.errors_moving(skin_matrices, base, moving)
        return self.renderer.errors(skin_matrices)

    def log_likelihood(self, skin_matrices: np.ndarray, base: np.ndarray | None = None,
                       moving: frozenset[int] | None = None) -> np.ndarray:
        """log P(z | X) up to a constant for N poses -> (N,) (see `errors`)."""
        return -self.errors(skin_matrices, base, moving) / self.params.scale_m

    def mean_pixel_error(self, error_sum: float) -> float:
        """Error per measured subject pixel: a scale-free sign of how well a pose fits."""
        return error_sum / max(self.subject_pixels, 1)

    def residual(self, skin_matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rendered depth of one pose and its residual against the subject (metres).

        Residual: rendered - measured where both exist, +T where only the body is (unless a
        surface hides it there), -T where only the subject is, NaN elsewhere. The same pose asked
        again on the same frame (the recovery's, then the result's) is not rendered again.
        """
        key = np.ascontiguousarray(skin_matrix).tobytes()
        if self._residual is not None and self._residual[0] == key:
            return self._residual[1], self._residual[2]
        rendered = self.renderer.render_depth(skin_matrix[None])[0]
        t = self.params.truncation_m
        body, subj = rendered > 0, self.subject > 0
        res = np.full(rendered.shape, np.nan, np.float32)
        both = body & subj
        res[both] = np.clip(rendered[both] - self.subject[both], -t, t)
        surface = self.renderer.surface
        if surface is None:
            res[body & ~subj] = t
        else:
            hidden = pixel_errors(rendered, self.subject, self.error_model, surface) == 0
            res[body & ~subj & ~hidden] = t
        res[subj & ~body] = -t
        rendered.setflags(write=False)  # shared with the next caller of the same pose
        res.setflags(write=False)
        self._residual = (key, rendered, res)
        return rendered, res

    def close(self) -> None:
        self.renderer.close()
