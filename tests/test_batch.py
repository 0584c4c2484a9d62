"""`python -m tracker batch`: a folder of short recordings tracked on a local Dask cluster of two
workers, each result the same as `track` writes, the summary's figures those of `evaluate`, a
second run that tracks nothing, and a broken file reported while the others finish."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import RECORDINGS

from tracker.__main__ import main
from tracker.batch import progress
from tracker.batch.sources import BatchError, done_summary, find_jobs, params_hash
from tracker.batch.summary import FRAME_STATUSES, POOLED_NAME
from tracker.batch.task import render_share
from tracker.evaluate.joints import evaluate
from tracker.io.recording import load_recording, save_recording
from tracker.io.results import load_result
from tracker.params import TrackerParams

NAMES = ("jumps", "reach", "walk")
FRAMES = 3
PARAMS = {"search": {"method": "icp"}, "init": {"fit_body": False, "limb_restarts": 0},
          "detect": False}  # a quick start: these tests are of the batch, not of the tracker


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of the bundled recordings' first frames, a broken file, and the parameters."""
    folder = tmp_path_factory.mktemp("batch")
    src = folder / "src"
    src.mkdir()
    for name in NAMES:
        r = load_recording(RECORDINGS / f"{name}.npz").first(FRAMES)
        save_recording(src / f"{name}.npz", r.depth, r.intrinsics, r.timestamps, r.meta, r.amplitude,
                       r.gt_joints, r.gt_joint_names)  # fmt: skip
    (src / "broken.npz").write_bytes(b"PK\x03\x04 not really a zip")
    (folder / "params.json").write_text(json.dumps(PARAMS))
    return folder


@pytest.fixture(scope="module")
def first_run(dataset: Path) -> tuple[int, str, str]:
    """The batch over the folder on a local cluster of two worker processes: (exit status,
    stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["batch", str(dataset / "src"), "--out", str(dataset / "out"), "--workers", "2",
                     "--params", str(dataset / "params.json")])  # fmt: skip
    return code, out.getvalue(), err.getvalue()


def test_batch_writes_what_track_writes_and_reports_the_broken_file(dataset: Path, first_run,
                                                                   tmp_path: Path) -> None:
    code, out, err = first_run
    assert code == 1  # the broken file failed; the others are done
    broken = [line for line in err.splitlines() if line.startswith("failed broken:")]
    assert len(broken) == 1 and "is damaged or truncated" in broken[0]
    for name in NAMES:
        assert f"{name}: {FRAMES} frames" in out
        reference = tmp_path / f"{name}.npz"
        assert main(["track", str(dataset / "src" / f"{name}.npz"), "--out", str(reference),
                     "--params", str(dataset / "params.json"), "--quiet"]) == 0  # fmt: skip
        track, batch = load_result(reference), load_result(dataset / "out" / f"{name}.result.npz")
        np.testing.assert_array_equal(batch.joints, track.joints)
        np.testing.assert_array_equal(batch.state, track.state)
        assert set(track.extras) < set(batch.extras)  # the same arrays, and the batch's own record


def test_summary_holds_each_recordings_figures_and_the_pooled_ones(dataset: Path, first_run) -> None:
    summary = json.loads((dataset / "out" / "summary.json").read_text())
    rows = {r["name"]: r for r in summary["recordings"]}
    assert sorted(rows) == ["broken", *NAMES]
    assert rows["broken"]["outcome"] == "failed" and rows["broken"]["frames"] is None
    for name in NAMES:
        row = rows[name]
        result = load_result(dataset / "out" / f"{name}.result.npz")
        scores = evaluate(result, load_recording(dataset / "src" / f"{name}.npz"))
        assert row["outcome"] == "tracked" and row["frames"] == FRAMES
        assert row["fps"] == pytest.approx(FRAMES / result.frame_seconds.sum())
        assert [row[s] for s in FRAME_STATUSES] == [int((result.extras["status"] == s).sum())
                                                    for s in FRAME_STATUSES]  # fmt: skip
        assert row["p_at_10cm"] == pytest.approx(scores["p_at_10cm"])
        assert row["mean_error_mm"] == pytest.approx(scores["mean_error_mm"])
        assert row["gt_joint_frames"] == FRAMES * 16
    done = [rows[n] for n in NAMES]
    pooled = summary["pooled"]
    assert pooled["frames"] == FRAMES * len(NAMES)
    assert pooled["outcome"] == "3 tracked, 0 skipped, 1 failed"
    assert pooled["p_at_10cm"] == pytest.approx(np.mean([r["p_at_10cm"] for r in done]))  # equal gt counts
    weights = [r["scored_joint_frames"] for r in done]
    assert pooled["mean_error_mm"] == pytest.approx(
        sum(r["mean_error_mm"] * w for r, w in zip(done, weights, strict=True)) / sum(weights))
    with (dataset / "out" / "summary.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert [r["name"] for r in table] == ["broken", *NAMES, POOLED_NAME]
    assert float(table[-1]["p_at_10cm"]) == pytest.approx(pooled["p_at_10cm"], rel=1e-5)


def test_a_second_run_tracks_nothing(dataset: Path, first_run, capsys) -> None:
    """Named one by one this time: the same names, so the same results, all found done before
    any cluster starts; nothing is written but the summary."""
    out = dataset / "out"
    before = {n: (out / f"{n}.result.npz").stat().st_mtime_ns for n in NAMES}
    first = json.loads((out / "summary.json").read_text())
    code = main(["batch", *(str(dataset / "src" / f"{n}.npz") for n in NAMES), "--out", str(out),
                 "--scheduler", "tcp://127.0.0.1:1", "--params", str(dataset / "params.json")])  # fmt: skip
    assert code == 0
    assert "3 of 3 recordings already tracked with these parameters; tracking 0" in capsys.readouterr().out
    assert {n: (out / f"{n}.result.npz").stat().st_mtime_ns for n in NAMES} == before
    again = json.loads((out / "summary.json").read_text())
    assert [r["outcome"] for r in again["recordings"]] == ["skipped"] * 3
    old = {r["name"]: r for r in first["recordings"]}
    for row in again["recordings"]:
        assert {k: v for k, v in row.items() if k != "outcome"} == {
            k: v for k, v in old[row["name"]].items() if k != "outcome"}


def test_an_existing_scheduler_gets_the_work(dataset: Path, tmp_path: Path, capsys) -> None:
    """`--scheduler` on a cluster started elsewhere (here one in this process, threads for workers:
    quick to start); a file that fails at once is enough to see the work go there and come back."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, processes=False, dashboard_address=":0") as cluster:
        code = main(["batch", str(dataset / "src" / "broken.npz"), "--out", str(tmp_path),
                     "--scheduler", cluster.scheduler_address])  # fmt: skip
    assert code == 1
    assert capsys.readouterr().err.startswith("failed broken: Recording ")
    [row] = json.loads((tmp_path / "summary.json").read_text())["recordings"]
    assert row["outcome"] == "failed" and "damaged or truncated" in row["error"]


def test_a_result_is_stale_when_its_input_or_parameters_change(dataset: Path, first_run, tmp_path) -> None:
    src, out = tmp_path / "src", tmp_path / "out"
    src.mkdir()
    out.mkdir()
    shutil.copy2(dataset / "src" / "walk.npz", src / "walk.npz")
    shutil.copy2(dataset / "out" / "walk.result.npz", out / "walk.result.npz")
    [job] = find_jobs([src / "walk.npz"], out)
    digest = params_hash(TrackerParams.from_dict(PARAMS), "auto")
    assert done_summary(job, out, digest) is not None
    more_processes = TrackerParams.from_dict({**PARAMS, "render_processes": 1})  # how, not what
    assert done_summary(job, out, params_hash(more_processes, "auto")) is not None
    assert done_summary(job, out, params_hash(TrackerParams(), "auto")) is None
    assert done_summary(job, out, params_hash(TrackerParams.from_dict(PARAMS), "upright")) is None
    os.utime(src / "walk.npz", ns=(1, 1))  # touched: the content hash says it is the same
    assert done_summary(job, out, digest) is not None
    r = load_recording(src / "walk.npz")
    save_recording(src / "walk.npz", r.depth[:, ::-1], r.intrinsics, r.timestamps, r.meta)
    assert done_summary(job, out, digest) is None


def test_sources_are_searched_and_named(tmp_path: Path) -> None:
    (tmp_path / "a" / "pngs").mkdir(parents=True)
    (tmp_path / "a" / "out").mkdir()
    (tmp_path / "a" / "pngs" / "0.png").touch()
    for name in ("a/x.npz", "a/x.result.npz", "a/seq_01.bin", "a/s.cal.bin", "a/a1_s1_depth.mat",
                 "a/a1_s1_skeleton.mat", "a/notes.txt", "a/.x.npz.123.tmp", "a/out/y.npz"):
        (tmp_path / name).touch()
    jobs = find_jobs([tmp_path / "a"], tmp_path / "a" / "out")
    assert [(j.name, j.fmt) for j in jobs] == [
        ("a1_s1", "utd-mhad"), ("pngs", "png"), ("s", "stanford-tof"), ("seq_01", "stanford-eval"),
        ("x", "recording")]  # fmt: skip
    with pytest.raises(BatchError, match="would both write x.result.npz"):
        find_jobs([tmp_path / "a", tmp_path / "a" / "x.npz"], tmp_path / "out")
    with pytest.raises(BatchError, match="does not exist"):
        find_jobs([tmp_path / "nothing"], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BatchError, match="no recordings found"):
        find_jobs([tmp_path / "empty"], tmp_path / "out")


def test_progress_without_a_terminal_is_plain_lines(monkeypatch, capsys) -> None:
    monkeypatch.setattr(progress, "PROGRESS_INTERVAL_S", 0.0)
    for quiet in (False, True):
        stream = io.StringIO()
        bar = progress.BatchProgress(2, quiet, stream=stream)
        bar.frames("a", 3, total=5)
        bar.frames("a", 2, total=5)
        bar.finished("a: 5 frames", failed=False)
        bar.frames("b", 4, total=10)
        bar.close()
        bar.frames("b", 6, total=10)  # after the end: dropped
        lines = stream.getvalue().splitlines()
        if quiet:
            assert lines == []
        else:
            assert lines[-1].startswith("recordings 1/2, frames 9/15 of those started, ")
            assert len(lines) == 4 and "\r" not in stream.getvalue()
        assert capsys.readouterr().out == "a: 5 frames\n"


def test_render_processes_share_the_cores_among_a_hosts_workers() -> None:
    assert render_share(2, cores=2, workers_on_host=2) == 1
    assert render_share(2, cores=16, workers_on_host=1) == 2  # never more than asked for
    assert render_share(8, cores=16, workers_on_host=4) == 4
    assert render_share(2, cores=2, workers_on_host=4) == 1  # at least one


@pytest.mark.parametrize(("args", "message"), [
    (["--workers", "0"], "--workers 0: give a whole number of at least 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
])  # fmt: skip
def test_bad_options_are_one_line(args: list[str], message: str, tmp_path: Path, capsys) -> None:
    assert main(["batch", str(tmp_path), "--out", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
