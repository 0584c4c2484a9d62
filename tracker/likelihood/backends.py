"""The renderer a backend name stands for: the GL renderer (one process or a pool) or the numpy reference.

Kept apart from the interface (tracker.likelihood.render) so that the implementations import the
interface and the choice between them imports the implementations, with no circle."""

from __future__ import annotations

from typing import Literal

from tracker.io.recording import Intrinsics
from tracker.likelihood.render import DepthRenderer, ErrorModel


def make_renderer(
    camera: Intrinsics,
    error_model: ErrorModel,
    backend: Literal["gl", "ref"] = "gl",
    batch: int = 256,
    crop: bool = True,
    processes: int = 1,
) -> DepthRenderer:
    """The renderer for `backend`: "gl" (fast; raises OpenGLUnavailable without EGL) or "ref".

    `batch` is how many hypotheses the GL renderer draws per pass (tiles of one atlas); with
    `crop` its tiles hold only the pixels a batch can change. With `processes` > 1 each batch is
    shared out among that many GL renderers, one per process (see tracker.likelihood.pool).
    """
    if backend == "gl" and processes > 1:
        from tracker.likelihood.pool import PooledRenderer

        return PooledRenderer(camera, error_model, batch=batch, crop=crop, processes=processes)
    if backend == "gl":
        from tracker.likelihood.gl import GLDepthRenderer

        return GLDepthRenderer(camera, error_model, batch=batch, crop=crop)
    if backend == "ref":
        from tracker.likelihood.reference import RefDepthRenderer

        return RefDepthRenderer(camera, error_model)
    raise ValueError(f'backend must be "gl" or "ref", got {backend!r}')
