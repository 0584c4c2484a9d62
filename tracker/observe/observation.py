"""What a frame shows before any pose is searched: stages (1) and (2) of Tracker.step.

A frame is reduced to the working resolution, preprocessed (planes, the subject) and, with a
subject in view, its heads, hands and feet detected, and the solver's view and the surfaces that
may hide the body made. None of it needs the pose, only the previous frame's preprocessing, so
the next frame can be observed elsewhere while this one is tracked (tracker.pipeline).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tracker.io.recording import Frame
from tracker.observe.detect import Detection, DetectorError, detect_frame
from tracker.observe.preprocess import Preprocessed, hiding_surfaces, preprocess
from tracker.observe.reduce import reduced_frame, reduction_factor
from tracker.params import TrackerParams
from tracker.search.solver import SolverFrame, solver_frame


@dataclass(frozen=True, eq=False)
class Observation:
    """One frame as the tracker sees it before searching: at the working resolution,
    preprocessed, and, with a subject in view, its detections, the surfaces that may hide the body
    and the solver's view (ICP only)."""

    frame: Frame
    pre: Preprocessed
    reduction: int
    timings: dict[str, float]
    subject: bool = False
    detections: list[Detection] = field(default_factory=list)
    hiding: np.ndarray | None = None
    solver_view: SolverFrame | None = None


def observe(frame: Frame, params: TrackerParams, previous: Preprocessed | None) -> Observation:
    """The frame observed; `previous` is the last frame's `pre` (its planes carry over)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    reduction = reduction_factor(frame.intrinsics.width, params.work_width)
    frame = reduced_frame(frame, reduction)
    pre = preprocess(frame, params.preprocess, previous=previous)
    if int(pre.subject_mask.sum()) < params.init.min_subject_px:
        timings["preprocess"] = time.perf_counter() - t0
        return Observation(frame, pre, reduction, timings)
    lkp = params.likelihood
    hiding = hiding_surfaces(frame.depth, pre, lkp.edge_px) if lkp.surfaces else None
    view = solver_frame(frame, pre, params.solver) if params.search.method == "icp" else None
    timings["preprocess"] = time.perf_counter() - t0
    detections = _detect(frame, pre, params, timings)
    return Observation(frame, pre, reduction, timings, True, detections, hiding, view)


def _detect(frame: Frame, pre: Preprocessed, params: TrackerParams,
            timings: dict[str, float]) -> list[Detection]:
    """Head/hand/foot detections (none with `detect` off)."""
    if not params.detect:
        return []
    t = time.perf_counter()
    try:
        found = detect_frame(frame, pre)
    except DetectorError:
        found = []  # a missing model file must not stop tracking; `detect` reports it
    timings["detect"] = time.perf_counter() - t
    return found
