"""What a Dask worker does with one recording: convert it if it is not a recording yet, track it
as `track` does, score it, write its result atomically and hand back its summary row.

A worker runs one tracker (and so one GL context and its render processes) at a time, whatever
its thread count, and gives it `render_processes` no larger than its share of the host's cores,
so that several workers on one machine do not oversubscribe it.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

from tracker.batch.sources import INPUT_KEY, SUMMARY_KEY, Job, input_identity
from tracker.batch.summary import empty_row, recording_row
from tracker.params import TrackerParams

EVENT_INTERVAL_S = 0.5  # frames done are reported to the client at most this often per worker
_ONE_TRACKER = threading.Lock()  # a worker with several threads still tracks one recording at a time


def host_of(address: str) -> str:
    """The host of a Dask address ("tcp://10.0.0.5:40123" -> "10.0.0.5")."""
    return urlparse(address).hostname or address


def render_share(requested: int, cores: int, workers_on_host: int) -> int:
    """render_processes for one of `workers_on_host` workers on a host of `cores` cores: the
    parameter's value, no more than the worker's share of the cores, at least 1."""
    return max(1, min(requested, cores // max(workers_on_host, 1)))


def track_job(job: Job, out_dir: str, params: TrackerParams, camera: str, params_sha256: str,
              host_workers: dict[str, int], topic: str) -> dict[str, Any]:
    """Track `job` into `out_dir`; its summary row, with outcome "failed" and the error's one line
    instead of an exception when the recording cannot be read, converted or tracked."""
    try:
        return _track(job, Path(out_dir), params, camera, params_sha256, host_workers, topic)
    except Exception as exc:  # any one recording's failure is reported and the batch goes on
        return empty_row(job.name, str(job.source), "failed", error_line(exc))


def error_line(exc: BaseException) -> str:
    """The error as one line: the project's own errors are already a sentence."""
    from tracker.evaluate.joints import EvaluationError
    from tracker.io.formats import FormatError
    from tracker.io.recording import RecordingError
    from tracker.io.results import ResultError
    from tracker.likelihood.render import OpenGLUnavailable

    own = (RecordingError, FormatError, ResultError, EvaluationError, OpenGLUnavailable)
    text = str(exc) if isinstance(exc, own) else f"{type(exc).__name__}: {exc}"
    return " ".join(text.split())


def _track(job: Job, out_dir: Path, params: TrackerParams, camera: str, params_sha256: str,
           host_workers: dict[str, int], topic: str) -> dict[str, Any]:
    from tracker.io.recording import load_recording
    from tracker.io.results import save_result
    from tracker.track import find_setup, track_as_set_up

    identity = input_identity(job, params_sha256)  # before reading: a change meanwhile retracks
    result_path = job.result_path(out_dir)
    result_path.parent.mkdir(parents=True, exist_ok=True)
    rec_path = job.recording_path(out_dir)
    if job.fmt != "recording":
        from tracker.io.formats.convert import convert

        convert(job.source, rec_path, job.fmt)
    rec = load_recording(rec_path)
    worker = _worker()
    workers_here = host_workers.get(host_of(worker.address), 1) if worker is not None else 1
    share = render_share(params.render_processes, os.cpu_count() or 1, workers_here)
    # A second process observing frames only pays where the worker has a second core of its own.
    params = replace(params, render_processes=share, pipelined=params.pipelined and share > 1)
    report = _FrameEvents(worker, topic, job.name, len(rec))
    with _ONE_TRACKER:
        setup = find_setup(rec, params, camera)
        result = track_as_set_up(rec, params, setup, on_frame=report)
    report.flush()
    row = recording_row(job.name, str(job.source), rec, result)
    extras = {**result.extras, INPUT_KEY: np.array(json.dumps(identity)),
              SUMMARY_KEY: np.array(json.dumps(row))}
    save_result(result_path, replace(result, extras=extras))
    return row


def _worker() -> Any:
    """The Dask worker running this task, or None outside one."""
    from distributed import get_worker

    try:
        return get_worker()
    except ValueError:
        return None


class _FrameEvents:
    """Frames done, sent to the client as events on `topic` ({"name", "frames", "total"}), at most
    one every EVENT_INTERVAL_S: enough for a progress bar, too few to load the scheduler."""

    def __init__(self, worker: Any, topic: str, name: str, total: int) -> None:
        self.worker, self.topic, self.name, self.total = worker, topic, name, total
        self.pending = 0
        self.last = time.monotonic()
        self._send()  # the total, so the client's frame count grows as recordings start

    def __call__(self, result: object, seconds: float) -> None:
        self.pending += 1
        if time.monotonic() - self.last >= EVENT_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        self._send()
        self.pending, self.last = 0, time.monotonic()

    def _send(self) -> None:
        if self.worker is not None:
            event = {"name": self.name, "frames": self.pending, "total": self.total}
            self.worker.log_event(self.topic, event)
