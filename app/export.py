"""Exports of a session: joint trajectories (CSV and the contract's result `.npz`) and an HTML replay.

Frames the worker has not tracked yet are exported like frames without an estimate (NaN joints,
status "untracked"), so a file always has one row per recording frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import viser

from app.session import ResultStore
from tracker.io.export.csv import joints_csv as tracker_joints_csv
from tracker.io.recording import JOINT_NAMES, Recording
from tracker.io.results import TrackResult, save_result
from tracker.model.skeleton import N_DOF
from tracker.params import TrackerParams


def track_result(store: ResultStore, recording: Recording, params: TrackerParams) -> TrackResult:
    """The stored results as a TrackResult (the format `python -m tracker track` writes).

    `params` is recorded as the session's current settings; frames tracked before a change used
    older ones."""
    n = len(recording)
    joints = np.full((n, len(JOINT_NAMES), 3), np.nan, np.float32)
    state = np.full((n, N_DOF), np.nan, np.float32)
    loglik = np.full(n, np.nan, np.float32)
    seconds = np.zeros(n)
    hypotheses = np.zeros(n, np.int32)
    status = np.full(n, "untracked", dtype="<U10")
    for s in store.items():
        r = s.result
        joints[r.index], state[r.index], loglik[r.index] = r.joints, r.state, r.log_likelihood
        seconds[r.index], hypotheses[r.index], status[r.index] = s.seconds, r.n_hypotheses, r.status
    return TrackResult(
        joints=joints, frame_seconds=seconds, state=state, log_likelihood=loglik,
        params=params.to_json(), extras={"hypotheses": hypotheses, "status": status},
    )  # fmt: skip


def joints_csv(result: TrackResult, recording: Recording) -> str:
    """One row per frame: frame, time, status, then x, y, z (metres, camera frame) per joint."""
    return tracker_joints_csv(result.joints, recording.timestamps, {"status": result.extras["status"]})


def write_tracks(store: ResultStore, recording: Recording, params: TrackerParams, out_dir: Path,
                 stem: str) -> tuple[Path, Path]:
    """Write `<stem>_joints.csv` and `<stem>_result.npz` into `out_dir`; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = track_result(store, recording, params)
    csv_path, npz_path = out_dir / f"{stem}_joints.csv", out_dir / f"{stem}_result.npz"
    csv_path.write_text(joints_csv(result, recording))
    save_result(npz_path, result)
    return csv_path, npz_path


def replay_html(server: viser.ViserServer, draw: Callable[[int], None], frames: Iterable[int],
                seconds_per_frame: float) -> str:
    """A standalone HTML page replaying the scene: the current scene, then `draw(i)` for each
    frame with a pause between. The drawing goes out to connected clients too (viser records
    what it sends), so call it where the live view may run through the frames."""
    serializer = server.get_scene_serializer()
    for i in frames:
        draw(i)
        serializer.insert_sleep(seconds_per_frame)
    return serializer.as_html()
