"""Exports of a session: joint trajectories (CSV and the contract's result `.npz`) and an HTML replay.

Frames the worker has not tracked yet are exported like frames without an estimate (NaN joints,
status "untracked"), so a file always has one row per recording frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import viser

from app.session import ResultStore
from tracker.io.export.csv import joints_csv as tracker_joints_csv
from tracker.io.recording import Recording
from tracker.io.results import TrackResult, save_result
from tracker.params import TrackerParams
from tracker.result import ResultWriter


def track_result(store: ResultStore, recording: Recording, params: TrackerParams) -> TrackResult:
    """The stored results as the result file `python -m tracker track` writes (one converter for
    both: tracker.result.ResultWriter), so every exporter and the evaluator read it.

    `params` is recorded as the session's current settings (its `smoothing` smooths the exported
    joints); frames tracked before a change used older ones."""
    writer = ResultWriter(len(recording), params, recording.timestamps)
    for stored in store.items():
        writer.add(stored.result, stored.seconds)
    return writer.finish()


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
