"""Depth rendering of posed-body hypotheses and the per-pixel error the likelihood is built on.

One interface, two implementations: `tracker.likelihood.gl` (moderngl on EGL, many hypotheses per draw,
the fast path) and `tracker.likelihood.reference` (numpy z-buffer, slow and obviously right, what tests hold
the GL path to). `tracker.likelihood.backends.make_renderer` picks one.

The error model lives here, once: `ErrorModel` documents it, `pixel_errors` is its numpy
definition, and the GL error shader is tested against that function.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Self

import numpy as np

from tracker.io.recording import Intrinsics
from tracker.model.skin import SkinnedMesh

NEAR_M = 0.1  # the renderers' clipping planes: surfaces outside [NEAR_M, FAR_M] (z, metres) are
FAR_M = 10.0  # not drawn. The camera itself is the recording's Intrinsics (OpenCV convention).


@dataclass(frozen=True)
class ErrorModel:
    """Per-pixel error between a rendered depth z_r and the measured subject depth z_m.

    Both depths are z in metres, 0 where there is no body (rendered) or no subject (measured).
    With T = truncation_m:

    - both present: min(d, T), where d = |z_r(p) - z_m(p)| if window == 0; with window = w > 0,
      d is the minimum of |z_r(q) - z_m(p)| over the rendered pixels q of the (2w+1)^2
      neighbourhood of p (inside the image), so a ray that hits the body one pixel beside where
      the model puts it is not punished for the sub-pixel miss;
    - only the body: T (the sensor sees no subject there), unless the pixel's `surface` can
      hide or touch the body there: a measured surface at z_s > 0 with z_r > z_s - contact (the
      body behind an occluder, or touching it; a pixel with no measurement near the subject is
      given a tiny z_s, so it hides anything), or the floor at z_s = -surface with
      |z_r - z_s| < contact (a foot on it): then 0;
    - only the subject: T (subject left unexplained); neither: 0.

    A hypothesis' error sum is the sum over all pixels, in metres; the likelihood turns sums
    into log-likelihoods.
    """

    truncation_m: float = 0.1
    window: int = 0
    contact_m: float = 0.05

    def __post_init__(self) -> None:
        if not self.truncation_m > 0:
            raise ValueError(f"truncation_m must be positive, got {self.truncation_m}")
        if self.window < 0:
            raise ValueError(f"window must be >= 0, got {self.window}")


def pixel_errors(rendered: np.ndarray, measured: np.ndarray, model: ErrorModel,
                 surface: np.ndarray | None = None) -> np.ndarray:
    """The per-pixel error of `ErrorModel`: (..., H, W) rendered, (H, W) measured and surface
    (None: no surfaces) -> (..., H, W).

    This is the definition; the GL error shader implements the same and is tested against it.
    """
    rendered = np.asarray(rendered, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    t, w = model.truncation_m, model.window
    has_r, has_m = rendered > 0, measured > 0
    if w == 0:
        d = np.abs(rendered - measured)
    else:
        h, wd = rendered.shape[-2:]
        pad = [(0, 0)] * (rendered.ndim - 2) + [(w, w), (w, w)]
        padded = np.pad(rendered, pad)  # outside the image counts as not rendered
        d = np.full(rendered.shape, np.inf)
        for dy in range(2 * w + 1):
            for dx in range(2 * w + 1):
                q = padded[..., dy : dy + h, dx : dx + wd]
                d = np.minimum(d, np.where(q > 0, np.abs(q - measured), np.inf))
    only_body = np.full(rendered.shape, t)
    if surface is not None:
        s = np.asarray(surface, dtype=np.float64)
        hidden = ((s > 0) & (rendered > s - model.contact_m)) | (
            (s < 0) & (np.abs(rendered + s) < model.contact_m))
        only_body = np.where(hidden, 0.0, t)
    return np.where(has_r & has_m, np.minimum(d, t),
                    np.where(has_r & ~has_m, only_body, np.where(has_m, t, 0.0)))


class OpenGLUnavailable(RuntimeError):  # noqa: N818 - names the condition, as callers read it
    """No EGL/OpenGL context could be created, so the GL renderer cannot run."""


class DepthRenderer(ABC):
    """Renders a skinned mesh in many poses and scores each against one observed frame.

    Skinning matrices are N x B x 4 x 4 and carry rest-pose points to the camera frame (see
    `tracker.model.skin.skin_vertices`). Call `set_mesh` once and `set_observation` per frame.
    """

    def __init__(self, camera: Intrinsics, error_model: ErrorModel) -> None:
        self.camera = camera
        self.error_model = error_model
        self.mesh: SkinnedMesh | None = None
        self.observation: np.ndarray | None = None
        self.surface: np.ndarray | None = None
        self._n_bones = 0

    def set_mesh(self, mesh: SkinnedMesh) -> None:
        """Use this mesh for every later call."""
        self.mesh = mesh
        self._n_bones = int(mesh.bone_indices.max()) + 1

    def set_observation(self, subject_depth: np.ndarray, surface: np.ndarray | None = None) -> None:
        """Score against this (H, W) subject depth, metres, 0 where there is no subject, and the
        (H, W) surfaces that may hide the body where the subject is not (see ErrorModel; None:
        none)."""
        depth = np.asarray(subject_depth, dtype=np.float32)
        shape = (self.camera.height, self.camera.width)
        if depth.shape != shape:
            raise ValueError(f"subject depth must have shape {shape} (H, W), got {depth.shape}")
        hide = np.zeros(shape, np.float32) if surface is None else np.asarray(surface, np.float32)
        if hide.shape != shape:
            raise ValueError(f"surface must have shape {shape} (H, W), got {hide.shape}")
        self.observation = np.ascontiguousarray(depth)
        self.surface = np.ascontiguousarray(np.where(depth > 0, np.float32(0), hide))

    @abstractmethod
    def errors(self, skin_matrices: np.ndarray) -> np.ndarray:
        """(N, B, 4, 4) skinning matrices -> (N,) float64 error sums (metres, see ErrorModel)."""

    def errors_moving(
        self, skin_matrices: np.ndarray, base: np.ndarray, moving: frozenset[int]
    ) -> np.ndarray:
        """`errors` of hypotheses that differ from the (B, 4, 4) `base` only in the matrices of
        the bones in `moving`; the same numbers, cheaper where a renderer can draw the rest once."""
        return self.errors(skin_matrices)

    @abstractmethod
    def render_depth(self, skin_matrices: np.ndarray) -> np.ndarray:
        """(N, B, 4, 4) skinning matrices -> (N, H, W) float32 depth z, metres, 0 = no body."""

    @abstractmethod
    def close(self) -> None:
        """Release what the renderer holds (a GL context); later calls are errors."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _checked(self, skin_matrices: np.ndarray, need_observation: bool) -> np.ndarray:
        """Validate a call's inputs; return the matrices as float32 (N, B, 4, 4)."""
        if self.mesh is None:
            raise RuntimeError("call set_mesh() before rendering")
        if need_observation and self.observation is None:
            raise RuntimeError("call set_observation() before asking for errors")
        m = np.asarray(skin_matrices, dtype=np.float32)
        if m.ndim != 4 or m.shape[2:] != (4, 4) or m.shape[1] < self._n_bones:
            raise ValueError(
                f"skin matrices must have shape (N, B >= {self._n_bones}, 4, 4), got {m.shape}"
            )
        return m
