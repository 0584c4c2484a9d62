"""`python -m tracker track` on bad files: one error line, exit status 2, no result file written."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import REPO, LeavesAMark
from hypothesis import given, settings
from recording_cases import T, broken_recordings, good_arrays, write_raw

from tracker.__main__ import main
from tracker.io.results import load_result

OLD_RESULT = b"an earlier result the failed run must leave alone"


def corrupted(path: Path) -> Path:
    """A valid file with bytes in the middle of its depth data overwritten (CRC mismatch)."""
    write_raw(path, depth=np.full((T, 60, 80), 1234, np.uint16), amplitude=None,
              intrinsics=np.array([60.0, 60.0, 40.0, 30.0]))  # fmt: skip
    data = bytearray(path.read_bytes())
    data[2000:2016] = b"\xff" * 16
    path.write_bytes(bytes(data))
    return path


def written(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def truncated(path: Path) -> Path:
    write_raw(path)
    path.write_bytes(path.read_bytes()[:-300])
    return path


# name -> (make the file at `path` given the pickle mark's path, a word stderr must contain)
CASES: dict[str, tuple[Any, str]] = {
    "truncated": (lambda p, m: truncated(p), "truncated"),
    "corrupted bytes": (lambda p, m: corrupted(p), "damaged"),
    "not a zip": (lambda p, m: written(p, b"depth,intrinsics\n1,2\n"), "not an .npz"),
    "empty file": (lambda p, m: written(p, b""), "not an .npz"),
    "float depth": (lambda p, m: write_raw(p, depth=np.ones((T, 6, 8), np.float32)), "uint16"),
    "depth of one image": (lambda p, m: write_raw(p, depth=np.ones((6, 8), np.uint16)), "(T, H, W)"),
    "missing intrinsics": (lambda p, m: write_raw(p, intrinsics=None), "intrinsics are missing"),
    "nan intrinsics": (lambda p, m: write_raw(p, intrinsics=np.array([np.nan, 1, 1, 1.0])), "finite"),
    "inf intrinsics": (lambda p, m: write_raw(p, intrinsics=np.array([10, 10, np.inf, 1.0])), "finite"),
    "zero focal length": (lambda p, m: write_raw(p, intrinsics=np.array([0, 10, 4, 3.0])), "fx, fy > 0"),
    "negative focal length": (lambda p, m: write_raw(p, intrinsics=np.array([10, -9, 4, 3.0])), "fx, fy > 0"),
    "time going backwards": (lambda p, m: write_raw(p, timestamps=np.array([0, 0.2, 0.1, 0.3])),
                             "strictly increasing"),  # fmt: skip
    "zero frames": (lambda p, m: write_raw(p, depth=np.zeros((0, 6, 8), np.uint16), timestamps=np.zeros(0),
                                           amplitude=None, gt_joints=None, gt_joint_names=None),
                    "0 frames"),  # fmt: skip
    "int32 depth over 65535": (lambda p, m: write_raw(p, depth=np.full((T, 6, 8), 65536, np.int32)), "65535"),
    "meta nested too deeply": (lambda p, m: write_raw(p, meta=np.array("[" * 50_000 + "]" * 50_000)),
                               "nested too deeply"),  # fmt: skip
    "pickled meta": (lambda p, m: write_raw(p, meta=np.array([LeavesAMark(m)], dtype=object)), "pickle"),
    "pickled depth": (lambda p, m: write_raw(p, depth=np.array([LeavesAMark(m)], dtype=object)), "pickle"),
}


def run_track(recording: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "tracker", "track", str(recording), "--out", str(out), *extra]
    return subprocess.run(command, capture_output=True, text=True, cwd=REPO, timeout=120)


def track_in_process(recording: Path, out: Path, *extra: str) -> tuple[int, str, str]:
    """`main(["track", ...])` with its stderr and stdout captured: the command line without the
    cost of a new process (the subprocess cases below check the process as a whole)."""
    err, text = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(text):
        code = main(["track", str(recording), "--out", str(out), *extra])
    return code, err.getvalue(), text.getvalue()


@pytest.mark.parametrize("case", CASES)
def test_track_refuses_a_bad_file_with_one_line_and_leaves_the_old_result(tmp_path: Path, case: str) -> None:
    make, word = CASES[case]
    mark = tmp_path / "unpickled"
    bad = make(tmp_path / "bad.npz", mark)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "R.npz"
    out.write_bytes(OLD_RESULT)
    code, err, text = track_in_process(bad, out)  # with the progress bar on: it must not add lines
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: ") and word in lines[0], err
    assert str(bad) in lines[0] and text == ""
    assert out.read_bytes() == OLD_RESULT and [f.name for f in out_dir.iterdir()] == ["R.npz"]
    assert not mark.exists()


@pytest.mark.parametrize("case", ["truncated", "pickled meta"])
def test_track_writes_no_result_for_a_bad_file(tmp_path: Path, case: str) -> None:
    make, _ = CASES[case]
    out = tmp_path / "R.npz"
    p = run_track(make(tmp_path / "bad.npz", tmp_path / "mark"), out, "--quiet")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_track_accepts_a_single_frame_with_extra_keys(tmp_path: Path) -> None:
    a = good_arrays()
    path = write_raw(tmp_path / "one.npz", depth=a["depth"][:1], timestamps=np.array([0.5]), amplitude=None,
                     gt_joints=a["gt_joints"][:1], notes=np.array("extra keys are allowed"))  # fmt: skip
    out = tmp_path / "R.npz"
    p = run_track(path, out, "--quiet")
    assert p.returncode == 0, p.stderr
    result = load_result(out)
    assert len(result) == 1 and np.isnan(result.joints).all()
    assert list(result.extras["status"]) == ["no_subject"]


@settings(max_examples=60, deadline=None)
@given(case=broken_recordings())
def test_track_on_any_mix_of_good_and_bad_parts(case: tuple[dict[str, Any], str | None]) -> None:
    changes, word = case
    with tempfile.TemporaryDirectory() as folder:
        path = write_raw(Path(folder) / "fuzzed.npz", **changes)
        out = Path(folder) / "R.npz"
        out.write_bytes(OLD_RESULT)
        code, err, _ = track_in_process(path, out, "--quiet")
        if word is None:  # a good file is tracked: one row per frame, nobody in a 6x8 image, said once
            assert code == 0 and err.startswith("warning: no person found") and len(err.splitlines()) == 1
            result = load_result(out)
            assert len(result) == T and np.isnan(result.joints).all()
        else:
            assert code == 2 and len(err.strip().splitlines()) == 1 and word in err
            assert out.read_bytes() == OLD_RESULT
