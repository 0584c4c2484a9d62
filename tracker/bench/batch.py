"""`bench batch`: recordings per minute of `python -m tracker batch` on local clusters of 1 and 2
workers (or other counts), measured side by side: every cluster is started first, then in each
round every worker count tracks the same recordings, taking turns (the order turned round from
one round to the next), so that a machine whose load changes weighs on all counts alike.

Every worker is warmed up (one short recording each: imports, the compiled solver, the body
mesh, the GL context) before the clock starts, so the figure is the rate of a long batch; the
start and the warm-up are reported beside it. The recordings are the bundled ones' first
frames, each copied `copies` times.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from tracker.batch.run import dask_client, run_batch
from tracker.batch.sources import find_jobs
from tracker.batch.task import render_share
from tracker.bench.report import DocsTarget
from tracker.io.recording import load_recording, save_recording
from tracker.params import TrackerParams

REPO = Path(__file__).resolve().parents[2]
WARM_FRAMES = 2


def make_recordings(folder: Path, frames: int, copies: int) -> None:
    """`copies` copies of each bundled recording's first `frames` frames in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    for path in sorted((REPO / "recordings").glob("*.npz")):
        r = load_recording(path).first(frames)
        for k in range(copies):
            save_recording(folder / f"{path.stem}_{k}.npz", r.depth, r.intrinsics, r.timestamps, r.meta,
                           r.amplitude, r.gt_joints, r.gt_joint_names)  # fmt: skip


def warmed_cluster(stack: contextlib.ExitStack, warm: Path, params: TrackerParams,
                   workers: int) -> tuple[Any, dict[str, float]]:
    """A local cluster of `workers`, held open by `stack`, each worker warmed up by one short
    recording; the client and the seconds the start and the warm-up took."""
    t0 = time.perf_counter()
    client = stack.enter_context(dask_client(workers))
    t1 = time.perf_counter()
    sources = sorted(warm.glob("*.npz"))
    for k, address in enumerate(client.nthreads()):
        path = str(sources[k % len(sources)])
        client.submit(_warm, path, params, workers, workers=[address], pure=False).result()
    return client, {"start_s": t1 - t0, "warm_up_s": time.perf_counter() - t1}


def timed_batch(client: Any, src: Path, out: Path, params: TrackerParams) -> dict[str, Any]:
    """The seconds one batch of the recordings in `src` takes on `client`'s cluster."""
    t0 = time.perf_counter()
    rows = run_batch(find_jobs([src], out), out, params, lambda: contextlib.nullcontext(client),
                     quiet=True, lines=False)
    seconds = time.perf_counter() - t0
    failed = [r for r in rows if r["outcome"] != "tracked"]
    if failed:
        raise RuntimeError(f"bench batch: {failed[0]['name']} was not tracked ({failed[0]['error']})")
    return {"seconds": seconds, "recordings": len(rows), "frames": sum(r["frames"] for r in rows),
            "load_average": os.getloadavg()[0]}


def _warm(path: str, params: TrackerParams, workers: int) -> None:
    """Track a recording's first frames on this worker, as its first batch task would."""
    from dataclasses import replace

    from tracker.track import track_recording

    share = render_share(params.render_processes, os.cpu_count() or 1, workers)
    track_recording(load_recording(path).first(WARM_FRAMES), replace(params, render_processes=share))


def run_batch_bench(out_dir: Path, params: TrackerParams, frames: int = 20, copies: int = 1,
                    rounds: int = 2, worker_counts: tuple[int, ...] = (1, 2),
                    docs: DocsTarget | None = None) -> dict[str, Any]:
    """Recordings per minute for each worker count (the median over `rounds`) and the speed-up
    over the first count; writes batch.json into `out_dir` and prints a table (with `docs`, also
    into the "batch" section of that benchmarks file)."""
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp, contextlib.ExitStack() as stack:
        src, warm = Path(tmp) / "recordings", Path(tmp) / "warm"
        make_recordings(src, frames, copies)
        make_recordings(warm, WARM_FRAMES, 1)
        clusters = {n: warmed_cluster(stack, warm, params, n) for n in worker_counts}
        for k in range(rounds):
            for n in worker_counts if k % 2 == 0 else worker_counts[::-1]:
                client, setup = clusters[n]
                run = {"round": k, "workers": n, **setup,
                       **timed_batch(client, src, Path(tmp) / f"out_{k}_{n}", params)}  # fmt: skip
                runs.append(run)
                print(f"round {k + 1}: {n} worker(s), {run['recordings']} recordings in "
                      f"{run['seconds']:.1f} s")
    cores = os.cpu_count() or 1
    rows = rates(runs, worker_counts, params.render_processes, cores)
    result = {"frames_per_recording": frames, "rounds": rounds, "cores": cores,
              "search_method": params.search.method, "rows": rows, "runs": runs}  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "batch.json").write_text(json.dumps(result, indent=2))
    table = markdown(result)
    print(table, end="")
    if docs is not None:
        docs.write("batch", table)
    return result


def rates(runs: list[dict[str, Any]], worker_counts: tuple[int, ...], render_processes: int,
          cores: int) -> list[dict[str, Any]]:
    """Per worker count, the median of its runs: seconds, recordings per minute, frames per
    second, and the speed-up in recordings per minute over the first count."""
    rows = []
    for n in worker_counts:
        mine = [r for r in runs if r["workers"] == n]
        seconds = statistics.median(r["seconds"] for r in mine)
        rows.append({"workers": n, "render_processes": render_share(render_processes, cores, n),
                     "recordings": mine[0]["recordings"], "frames": mine[0]["frames"], "seconds": seconds,
                     "recordings_per_min": 60.0 * mine[0]["recordings"] / seconds,
                     "frames_per_s": mine[0]["frames"] / seconds,
                     **{k: statistics.median(r[k] for r in mine)
                        for k in ("start_s", "warm_up_s", "load_average")}})  # fmt: skip
    for row in rows:
        row["speedup"] = row["recordings_per_min"] / rows[0]["recordings_per_min"]
    return rows


def markdown(result: dict[str, Any]) -> str:
    """The table of worker counts, rates and speed-up, with what was measured above it."""
    lines = [f"{result['rows'][0]['recordings']} recordings of {result['frames_per_recording']} frames "
             f"(the bundled ones, copied), search {result['search_method']}, {result['cores']} cores; "
             f"median of {result['rounds']} round(s), the worker counts taking turns on clusters "
             "started and warmed up before the clock starts; the load average (1 min) at each "
             "run's end says how busy the machine was.", "",
             "| workers | render processes each | seconds | recordings/min | frames/s | speed-up "
             "| cluster start s | warm-up s | load average |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in result["rows"]:
        lines.append(f"| {r['workers']} | {r['render_processes']} | {r['seconds']:.1f} | "
                     f"{r['recordings_per_min']:.1f} | {r['frames_per_s']:.1f} | {r['speedup']:.2f}x | "
                     f"{r['start_s']:.1f} | {r['warm_up_s']:.1f} | {r['load_average']:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"
