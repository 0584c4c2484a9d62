"""Tracking a whole recording: the loop behind `python -m tracker track`, for an upright camera or
one the camera set-up (tracker.observe.camera_setup) says is turned."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from tracker.io.export.csv import joints_csv
from tracker.io.recording import Recording
from tracker.io.results import TrackResult
from tracker.observe.camera_setup import CameraSetup, estimate_setup, turn_matrix, turned_recording
from tracker.params import TrackerParams
from tracker.pipeline import observations
from tracker.result import FrameResult, ResultWriter
from tracker.tracker import Tracker

MIN_CAMERA_HEIGHT_M = 0.2  # `--camera auto` takes a floor found nearer than this for none
PIPELINE_MIN_FRAMES = 15  # fewer frames are done before the observing process pays for its start
CAMERAS = ("auto", "upright")
"""`--camera`: auto finds the floor in the first frames; upright takes the images as they are."""


def track_frames(recording: Recording, params: TrackerParams) -> Iterator[tuple[FrameResult, float]]:
    """Each frame's result and the wall-clock seconds since the one before, in order.

    With `params.pipelined` the next frame is observed (preprocessed, its detections found) in a
    second process while this one is tracked (tracker.pipeline); the results are the same. Not
    for recordings of PIPELINE_MIN_FRAMES or fewer: the process's start (about a second and a half
    of CPU) would not pay for itself there."""
    tracker = Tracker(params)
    try:
        t = time.perf_counter()
        for result in _results(tracker, recording, params):
            now = time.perf_counter()
            yield result, now - t
            t = now
    finally:
        tracker.close()


def _results(tracker: Tracker, recording: Recording, params: TrackerParams) -> Iterator[FrameResult]:
    """`tracker`'s result of each frame, pipelined or one at a time as `track_frames` says."""
    if params.pipelined and len(recording) > PIPELINE_MIN_FRAMES:
        for obs in observations(iter(recording), params):
            tracker.previous = obs.pre
            yield tracker.track(obs)
    else:
        for frame in recording:
            yield tracker.step(frame)


def track_recording(
    recording: Recording,
    params: TrackerParams,
    on_frame: Callable[[FrameResult, float], None] | None = None,
) -> TrackResult:
    """Track every frame; a frame without an estimate gets NaN rows, never an exception.

    With `params.smoothing` > 0 the result's `joints` are the causally smoothed ones and the
    tracker's own estimates are kept as `joints_raw` (see ResultWriter); the FrameResults'
    joints are always raw.
    """
    writer = ResultWriter(len(recording), params, recording.timestamps)
    for r, dt in track_frames(recording, params):
        writer.add(r, dt)
        if on_frame is not None:
            on_frame(r, dt)
    return writer.finish()


def track_with_setup(rec: Recording, params: TrackerParams, setup: CameraSetup,
                     on_frame: Callable[[FrameResult, float], None] | None = None) -> TrackResult:
    """Track `rec` as an upright camera would see it: the images turned back by the set-up's
    quarter turns and the floor searched around its "up"; joints come back in `rec`'s camera
    frame (the `state` stays the turned camera's; extras say how it was turned)."""
    turns = setup.quarter_turns
    up = turn_matrix(-turns) @ setup.up
    p = replace(params, preprocess=replace(params.preprocess, floor_up=tuple(float(x) for x in up)))
    result = track_recording(turned_recording(rec, -turns), p, on_frame=on_frame)
    back = turn_matrix(turns).T
    extras = {k: (v @ back).astype(np.float32) if k == "joints_raw" else v for k, v in result.extras.items()}
    extras.update(camera_turns=np.array(turns), floor_plane=setup.floor_plane)
    return replace(result, joints=(result.joints @ back).astype(np.float32), extras=extras)


def find_setup(rec: Recording, params: TrackerParams, camera: str) -> CameraSetup | None:
    """The camera set-up `track --camera auto` tracks with (None for "upright", or where no
    floor is found, or one nearer than MIN_CAMERA_HEIGHT_M, which is some other surface)."""
    if camera not in CAMERAS:
        raise ValueError(f"camera {camera!r}: choose from {', '.join(CAMERAS)}")
    if camera == "upright":
        return None
    setup = estimate_setup((rec.frame(i) for i in range(len(rec))), params=params.preprocess)
    if setup is not None and setup.height_m < MIN_CAMERA_HEIGHT_M:
        return None
    return setup


def track_as_set_up(rec: Recording, params: TrackerParams, setup: CameraSetup | None,
                    on_frame: Callable[[FrameResult, float], None] | None = None) -> TrackResult:
    """What `track` writes for `rec`: turned back first where `setup` says the camera is turned
    (track_with_setup), else tracked as it is. `batch` tracks each recording through this too."""
    if setup is not None and setup.quarter_turns:
        return track_with_setup(rec, params, setup, on_frame=on_frame)
    return track_recording(rec, params, on_frame=on_frame)


def floor_frame_csv(rec: Recording, result: TrackResult, setup: CameraSetup) -> str:
    """A result's joints in the set-up's floor frame as CSV (the columns of the joint export)."""
    joints = setup.to_floor(result.joints.astype(np.float64))
    return joints_csv(joints, rec.timestamps - rec.timestamps[0],
                      {"estimated": list(np.isfinite(joints).all(axis=(1, 2)).astype(int))})  # fmt: skip
