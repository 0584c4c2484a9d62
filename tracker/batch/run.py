"""Running a batch on Dask distributed: a local cluster of worker processes, or an existing
scheduler whose workers see the same paths (a shared file system); the recordings already done
are left out, the others handed out one task each, and the summary written at the end.

The client (this process) finds the recordings and checks which are done; the workers read the
inputs and write the results. A worker that dies is replaced and its recording retried by Dask;
one that keeps failing is reported like any other failure.
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from tracker.batch import BatchError
from tracker.batch.progress import BatchProgress
from tracker.batch.sources import Job, done_summary, params_hash
from tracker.batch.summary import empty_row, write_summary
from tracker.batch.task import error_line, host_of, track_job
from tracker.io.text import significant
from tracker.params import TrackerParams

WORKER_WAIT_S = 60.0  # an existing scheduler without a worker for this long is an error


class ClusterError(BatchError):
    """The cluster cannot be started or reached."""


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A Dask client: on the scheduler at `scheduler`, else on a local cluster of `workers`
    processes (default: one per core) with one thread each, closed afterwards."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError('batch needs Dask distributed; install it with pip install "tofmocap[batch]" '
                           '(or "dask[distributed]").') from None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler} ({exc}); start one with "
                               "`dask scheduler` and check the address.") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise ClusterError(f"the scheduler at {scheduler} has no workers after {WORKER_WAIT_S:.0f} "
                                   f"s; start some with `dask worker {scheduler} --nthreads 1`.") from None
            yield client
        return
    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:  # fmt: skip
        client.wait_for_workers(n)
        yield client


def run_batch(jobs: Sequence[Job], out_dir: Path, params: TrackerParams,
              cluster: Callable[[], AbstractContextManager[Any]], camera: str = "auto", quiet: bool = False,
              lines: bool = True) -> list[dict[str, Any]]:
    """Track every job not done before into `out_dir` on the Dask client that `cluster()` opens
    (only when there is something to track) and write the summary; returns the summary rows
    (outcome "tracked", "skipped" or "failed"), each failure also reported on stderr. quiet: no
    progress; lines: a line on stdout per recording tracked."""
    digest = params_hash(params, camera)
    rows: list[dict[str, Any]] = []
    todo: list[Job] = []
    for job in jobs:
        row = done_summary(job, out_dir, digest)
        if row is None:
            todo.append(job)
        else:
            rows.append({**row, "outcome": "skipped", "source": str(job.source)})  # where it is now
    if rows and not quiet:
        print(f"{len(rows)} of {len(jobs)} recordings already tracked with these parameters; "
              f"tracking {len(todo)}")
    if todo:
        with cluster() as client:
            progress = BatchProgress(len(todo), quiet, lines)
            rows += _track_on(client, todo, out_dir, params, camera, digest, progress)
    write_summary(out_dir, rows)
    return rows


def _track_on(client: Any, todo: Sequence[Job], out_dir: Path, params: TrackerParams, camera: str,
              digest: str, progress: BatchProgress) -> list[dict[str, Any]]:
    """One task per job on `client`; the rows as the tasks finish."""
    from distributed import as_completed

    host_workers = dict(Counter(host_of(address) for address in client.nthreads()))
    topic = f"tracker-batch-{uuid.uuid4().hex}"
    client.subscribe_topic(topic, lambda event: progress.frames(event[1]["name"], event[1]["frames"],
                                                                event[1]["total"]))
    futures = {client.submit(track_job, job, str(out_dir), params, camera, digest, host_workers, topic,
                             key=f"track-{job.name}-{uuid.uuid4().hex[:8]}", pure=False): job
               for job in todo}  # fmt: skip
    rows = []
    try:
        for future in as_completed(futures):
            job = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # the worker died (KilledWorker), or the task could not run
                row = empty_row(job.name, str(job.source), "failed", f"the task stopped: {error_line(exc)}")
            rows.append(row)
            progress.finished(row_line(row), failed=row["outcome"] == "failed")
    finally:
        client.cancel(list(futures))  # after Ctrl-C, leave nothing running on a shared cluster
        client.unsubscribe_topic(topic)
        progress.close()
    return rows


def row_line(row: dict[str, Any]) -> str:
    """One recording's outcome as a line for people."""
    if row["outcome"] == "failed":
        return f"failed {row['name']}: {row['error']}"
    text = f"{row['name']}: {row['frames']} frames"
    if row["fps"] is not None:
        text += f" at {significant(row['fps'])} frames/s"
    if row["p_at_10cm"] is not None:
        text += f", P@10cm {row['p_at_10cm']:.1%}"
    if row["mean_error_mm"] is not None:
        text += f", mean error {row['mean_error_mm']:.1f} mm"
    return text
