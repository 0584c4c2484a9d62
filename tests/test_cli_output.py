"""The command line in real use: output paths refused before the work, clean-up that never hides
the error, progress lines in a log, a run that finds nobody, and slow rates that stay readable."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO

import tracker.__main__ as cli
from tracker.io import npzfile
from tracker.io.outpath import output_problem
from tracker.io.recording import JOINT_NAMES, save_recording
from tracker.io.results import ResultError, TrackResult, load_result, save_result
from tracker.io.text import significant

FRAMES = 3
NOBODY = re.compile(rf"^warning: no person found in any of the {FRAMES} frames: check the camera set-up")
PROGRESS = re.compile(rf"^frame (\d+)/{FRAMES} \(no_subject\), [\d.]+ frames/s, about \d+ s left$")


@pytest.fixture
def empty_room(tmp_path: Path) -> Path:
    """A few frames of all-zero depth: nobody in view, tracked in milliseconds."""
    path = tmp_path / "empty.npz"
    save_recording(path, np.zeros((FRAMES, 6, 8), np.uint16), (10.0, 10.0, 3.5, 2.5),
                   np.arange(FRAMES) / 30.0, {"sensor": "test", "fps": 30.0, "source": "test"})  # fmt: skip
    return path


def run(*args: str) -> tuple[int, str, str]:
    """`main(args)` in this process with stdout and stderr captured."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = cli.main(list(args))
    return code, err.getvalue(), out.getvalue()


def assert_one_error_line(code: int, err: str, *words: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: cannot write "), err
    assert "Traceback" not in err and all(w in lines[0] for w in words), err


@pytest.fixture
def no_tracking(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tracking, if it ever starts, fails the test."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("tracking started before the output path was checked")

    monkeypatch.setattr("tracker.track.track_recording", refuse)
    monkeypatch.setattr("tracker.track.track_with_setup", refuse)


@contextlib.contextmanager
def unwritable(path: Path) -> Iterator[None]:
    """A file or folder refusing writes for real: by its mode, or (root ignores modes) immutable."""
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(0o555 if path.is_dir() else 0o444)
        try:
            yield
        finally:
            path.chmod(mode)
        return
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(path)], capture_output=True).returncode != 0:
        pytest.skip("running as root, where modes do not stop writes, and chattr +i is not available here")
    try:
        yield
    finally:
        subprocess.run([chattr, "-i", str(path)], check=True)


def _file(path: Path) -> Path:
    path.write_text("not a folder")
    return path


def _folder(path: Path) -> Path:
    path.mkdir()
    return path


# name -> (the output path to try, made in the test's folder; words the error line must contain)
BAD_OUTPUTS: dict[str, tuple[Callable[[Path], Path], str]] = {
    "missing folder": (lambda d: d / "no-such-folder" / "R.npz", "does not exist"),
    "parent is a file": (lambda d: _file(d / "a-file") / "R.npz", "a-file is a file, not a folder"),
    "ancestor is a file": (lambda d: _file(d / "a-file") / "sub" / "R.npz", "a-file is a file, not a folder"),
    "output is a folder": (lambda d: _folder(d / "a-folder"), "is a folder; name a file in it"),
}


def test_an_in_place_writer_needs_only_the_existing_file_to_be_writable(tmp_path: Path) -> None:
    folder = _folder(tmp_path / "locked")
    existing = _file(folder / "take.csv")
    with unwritable(folder):
        assert output_problem(existing, in_place=True) is None
        assert "cannot be written to" in (output_problem(existing) or "")  # a rename needs the folder
    assert output_problem(Path(os.devnull), in_place=True) is None  # a device: written as it is


@pytest.mark.parametrize("case", BAD_OUTPUTS)
def test_track_refuses_an_output_path_before_tracking(empty_room: Path, tmp_path: Path, case: str,
                                                      no_tracking: None) -> None:
    make, words = BAD_OUTPUTS[case]
    out = make(tmp_path)
    code, err, text = run("track", str(empty_room), "--out", str(out))
    assert_one_error_line(code, err, str(out), words)
    assert text == "" and not (tmp_path / "no-such-folder").exists()


def test_track_refuses_a_read_only_folder_before_tracking(empty_room: Path, tmp_path: Path,
                                                          no_tracking: None) -> None:
    folder = _folder(tmp_path / "locked")
    with unwritable(folder):
        code, err, _ = run("track", str(empty_room), "--out", str(folder / "R.npz"))
        assert_one_error_line(code, err, str(folder), "cannot be written to")
        assert list(folder.iterdir()) == []  # the check's own probe left nothing either


def test_track_refuses_a_floor_frame_path_before_tracking(empty_room: Path, tmp_path: Path,
                                                          no_tracking: None) -> None:
    out, csv = tmp_path / "R.npz", tmp_path / "missing" / "floor.csv"
    code, err, _ = run("track", str(empty_room), "--out", str(out), "--floor-frame", str(csv))
    assert_one_error_line(code, err, str(csv), "does not exist")
    assert not out.exists()


def test_floor_frame_without_a_floor_is_refused_before_tracking(empty_room: Path, tmp_path: Path,
                                                                no_tracking: None) -> None:
    out = tmp_path / "R.npz"
    code, err, _ = run("track", str(empty_room), "--out", str(out), "--floor-frame", str(tmp_path / "f.csv"),
                       "--camera", "upright")  # fmt: skip
    assert code == 2 and err.strip() == "error: --floor-frame needs the floor: --camera upright skips it."
    assert not out.exists()


def test_the_whole_process_gives_one_line_and_no_file(empty_room: Path, tmp_path: Path) -> None:
    out = _file(tmp_path / "a-file") / "R.npz"
    p = subprocess.run([sys.executable, "-m", "tracker", "track", str(empty_room), "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO, timeout=120)  # fmt: skip
    assert_one_error_line(p.returncode, p.stderr, "is a file, not a folder")
    assert p.stdout == "" and sorted(f.name for f in tmp_path.iterdir()) == ["a-file", "empty.npz"]


def test_convert_export_and_camera_refuse_their_output_first(empty_room: Path, tmp_path: Path) -> None:
    missing = tmp_path / "missing"
    # convert: the source (an empty folder) would be refused too; the output is checked first
    code, err, _ = run("convert", str(_folder(tmp_path / "pngs")), "--out", str(missing / "rec.npz"))
    assert_one_error_line(code, err, "rec.npz", "does not exist")
    result = tmp_path / "R.npz"
    assert run("track", str(empty_room), "--out", str(result), "--quiet")[0] == 0
    for fmt in ("bvh", "csv", "gltf"):  # a result without estimates: exporting it would fail later
        code, err, _ = run("export", str(result), "--format", fmt, "--out", str(missing / "take"))
        assert_one_error_line(code, err, "take", "does not exist")
    code, err, _ = run("camera", str(empty_room), "--result", str(result), "--out", str(missing / "f.csv"))
    assert_one_error_line(code, err, "f.csv", "does not exist")
    assert not missing.exists()


def test_export_refuses_an_existing_file_it_cannot_overwrite(empty_room: Path, tmp_path: Path) -> None:
    result = tmp_path / "R.npz"
    assert run("track", str(empty_room), "--out", str(result), "--quiet")[0] == 0
    target = _file(tmp_path / "take.csv")
    with unwritable(target):
        code, err, _ = run("export", str(result), "--format", "csv", "--out", str(target))
    assert_one_error_line(code, err, "take.csv", "the file cannot be written to")
    assert target.read_text() == "not a folder"


def refused_unlink(self: Path, missing_ok: bool = False) -> None:
    raise PermissionError(13, "Permission denied", str(self))


def test_a_write_into_a_file_reports_its_own_error_not_the_clean_up(tmp_path: Path) -> None:
    """Called directly (no command-line check first): removing the temporary file fails as well,
    with NotADirectoryError, and the caller still gets the one sentence."""
    with pytest.raises(ResultError, match=r"^Cannot save result .*check that the folder exists"):
        save_result(_file(tmp_path / "a-file") / "R.npz", nobody_result(2))


def test_a_refused_clean_up_does_not_replace_the_write_error(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(Path, "unlink", refused_unlink)
    with pytest.raises(ResultError, match=r"^Cannot save result .*check that the folder exists"):
        save_result(tmp_path, nobody_result(2))  # renaming onto a folder fails, then so does the clean-up


def test_an_interrupted_write_is_not_replaced_by_the_clean_up_error(tmp_path: Path, monkeypatch) -> None:
    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(np.lib.format, "write_array", interrupted)
    monkeypatch.setattr(Path, "unlink", refused_unlink)
    with pytest.raises(KeyboardInterrupt):
        npzfile.write_npz_atomic(tmp_path / "R.npz", {"a": np.zeros(3)}, "x", ResultError, zipfile.ZIP_STORED)
    assert not (tmp_path / "R.npz").exists()


def test_progress_lines_and_the_nobody_warning_in_a_log_file(empty_room: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "PROGRESS_INTERVAL_S", 0.0)  # a line for every frame
    out, log = tmp_path / "R.npz", tmp_path / "log.txt"
    with log.open("w") as stream, contextlib.redirect_stderr(stream):
        with contextlib.redirect_stdout(io.StringIO()):
            assert cli.main(["track", str(empty_room), "--out", str(out)]) == 0
    lines = log.read_text().splitlines()
    assert "\r" not in log.read_text() and len(lines) == FRAMES + 1, lines
    assert [int(PROGRESS.match(line).group(1)) for line in lines[:-1]] == [1, 2, 3], lines
    assert NOBODY.match(lines[-1]), lines[-1]
    assert len(load_result(out)) == FRAMES  # the result is written all the same


def test_quiet_and_a_short_run_print_no_progress_lines(empty_room: Path, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "PROGRESS_INTERVAL_S", 0.0)
    code, err, text = run("track", str(empty_room), "--out", str(tmp_path / "R.npz"), "--quiet")
    assert code == 0 and NOBODY.match(err) and len(err.splitlines()) == 1, err  # the warning stays
    assert text.startswith(f"wrote {tmp_path / 'R.npz'}: {FRAMES} frames at ")
    monkeypatch.setattr(cli, "PROGRESS_INTERVAL_S", 3600.0)
    code, err, _ = run("track", str(empty_room), "--out", str(tmp_path / "R.npz"))
    assert code == 0 and len(err.splitlines()) == 1, err


def test_a_tracked_process_logs_to_a_file_without_a_bar(empty_room: Path, tmp_path: Path) -> None:
    out, log = tmp_path / "R.npz", tmp_path / "log.txt"
    with log.open("w") as stream:
        command = [sys.executable, "-m", "tracker", "track", str(empty_room), "--out", str(out)]
        p = subprocess.run(command, stdout=subprocess.PIPE, stderr=stream, text=True, cwd=REPO, timeout=120)
    text = log.read_text()
    assert p.returncode == 0 and "\r" not in text and "Traceback" not in text
    assert len(text.splitlines()) == 1 and NOBODY.match(text), text  # faster than one progress line
    assert len(load_result(out)) == FRAMES


def nobody_result(n: int, seconds: float = 0.01) -> TrackResult:
    return TrackResult(joints=np.full((n, 16, 3), np.nan, np.float32), frame_seconds=np.full(n, seconds),
                       state=np.zeros((n, 7), np.float32), log_likelihood=np.zeros(n, np.float32),
                       params=json.dumps({}))  # fmt: skip


def test_evaluate_prints_a_slow_rate_with_its_digits(tmp_path: Path) -> None:
    rec, res = tmp_path / "rec.npz", tmp_path / "R.npz"
    gt = np.tile(np.float32([0.0, 0.0, 3.0]), (FRAMES, len(JOINT_NAMES), 1))
    save_recording(rec, np.ones((FRAMES, 6, 8), np.uint16), (10.0, 10.0, 3.5, 2.5), np.arange(FRAMES) / 30.0,
                   {"sensor": "test", "fps": 30.0, "source": "test"}, gt_joints=gt,
                   gt_joint_names=list(JOINT_NAMES))  # fmt: skip
    save_result(res, nobody_result(FRAMES, seconds=25.0))
    code, err, text = run("evaluate", str(res), str(rec))
    assert code == 0, err
    assert "tracker 0.0400 fps (median 0.0400)" in text.splitlines()[-1]


@pytest.mark.parametrize(("value", "digits", "text"), [
    (0.04, 3, "0.0400"), (0.0412, 2, "0.041"), (4.123, 2, "4.1"), (60.0, 3, "60.0"), (9.996, 3, "10.0"),
    (1234.5, 3, "1234"), (0.0, 3, "0"),
])  # fmt: skip
def test_significant_digits(value: float, digits: int, text: str) -> None:
    assert significant(value, digits) == text
