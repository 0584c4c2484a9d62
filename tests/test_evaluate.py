"""Result files and evaluate: exact scores for known errors, the report, every refusal."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import LeavesAMark

from tracker.evaluate.joints import EvaluationError, evaluate, format_report, run_evaluate
from tracker.io.recording import JOINT_NAMES, Intrinsics, gt_in_vocabulary, load_recording, save_recording
from tracker.io.results import ResultError, TrackResult, load_result, save_result

T, H, W = 6, 4, 5
# Every joint but right_ankle, in an order other than the vocabulary's.
GT_NAMES = tuple(reversed([n for n in JOINT_NAMES if n != "right_ankle"]))
HEAD, RIGHT_ANKLE = JOINT_NAMES.index("head"), JOINT_NAMES.index("right_ankle")
NO_ESTIMATE_FRAME = 2  # the tracker gave NaN for every joint
LEFT_WRIST_UNKNOWN_FRAME = 4  # ground truth lacks left_wrist
NO_GT_FRAME = 5  # ground truth lacks every joint
FRAME_SECONDS = [0.01, 0.02, 0.01, 0.03, 0.01, 0.02]  # 0.1 s in all, median 0.015 s


def make_recording(path: Path, gt: bool = True) -> Path:
    """A tiny recording; its ground truth has the gaps the constants above name."""
    rng = np.random.default_rng(0)
    extra: dict[str, Any] = {}
    if gt:
        joints = rng.uniform([-0.5, -0.8, 2.0], [0.5, 0.8, 3.0], (T, len(GT_NAMES), 3))
        joints[LEFT_WRIST_UNKNOWN_FRAME, GT_NAMES.index("left_wrist")] = np.nan
        joints[NO_GT_FRAME] = np.nan
        extra = {"gt_joints": joints.astype(np.float32), "gt_joint_names": GT_NAMES}
    save_recording(
        path, rng.integers(0, 4000, (T, H, W)).astype(np.uint16), Intrinsics(5, 5, 2, 1.5, W, H),
        np.arange(T) / 30.0, {"sensor": "test", "fps": 30, "source": "test"}, **extra,
    )  # fmt: skip
    return path


def make_result(n_frames: int = T, **changes: Any) -> TrackResult:
    """A result with no estimate; `changes` replace its fields."""
    fields: dict[str, Any] = {
        "joints": np.full((n_frames, 16, 3), np.nan, np.float32),
        "frame_seconds": np.full(n_frames, 0.01),
        "state": np.zeros((n_frames, 7), np.float32),
        "log_likelihood": np.zeros(n_frames, np.float32),
        "params": json.dumps({"iterations": 3}),
    }
    return TrackResult(**{**fields, **changes})


def offset_result(recording_path: Path) -> TrackResult:
    """Every joint 50 mm off its ground truth and the head 150 mm off, with NaN gaps."""
    gt = gt_in_vocabulary(load_recording(recording_path))
    offsets = np.tile(np.float32([0.03, 0.04, 0.0]), (16, 1))  # 50 mm
    offsets[HEAD] = [0.09, 0.12, 0.0]  # 150 mm
    joints = gt + offsets
    joints[np.isnan(joints)] = 1.0  # estimates where there is no ground truth are ignored
    joints[NO_ESTIMATE_FRAME] = np.nan
    return make_result(joints=joints, frame_seconds=FRAME_SECONDS)


@pytest.fixture
def recording_path(tmp_path: Path) -> Path:
    return make_recording(tmp_path / "take.npz")


# 15 joints with ground truth in frames 0-4, less left_wrist in frame 4: 74 joint-frames; the
# 15 of frame 2 have no estimate; of the 59 scored, the head's 4 are 150 mm off, 55 are 50 mm.
EXPECTED_MEAN_MM = (4 * 150 + 55 * 50) / 59
EXPECTED_P = 55 / 74


def test_known_offsets_give_exact_scores(recording_path: Path) -> None:
    metrics = evaluate(offset_result(recording_path), load_recording(recording_path))
    assert set(metrics) == {
        "mean_error_mm", "p_at_10cm", "per_joint", "frames", "fps", "median_fps", "missing",
    }  # fmt: skip
    assert metrics["mean_error_mm"] == pytest.approx(EXPECTED_MEAN_MM, abs=1e-3)
    assert metrics["p_at_10cm"] == pytest.approx(EXPECTED_P)
    assert metrics["frames"] == 5
    assert metrics["missing"] == 15
    assert metrics["fps"] == pytest.approx(T / 0.1)
    assert metrics["median_fps"] == pytest.approx(1 / 0.015)


def test_per_joint_scores(recording_path: Path) -> None:
    per_joint = evaluate(offset_result(recording_path), load_recording(recording_path))["per_joint"]
    assert list(per_joint) == list(JOINT_NAMES)
    head, neck, wrist = per_joint["head"], per_joint["neck"], per_joint["left_wrist"]
    assert head["mean_error_mm"] == pytest.approx(150, abs=1e-3)
    assert (head["p_at_10cm"], head["frames"], head["missing"]) == (0.0, 5, 1)
    assert neck["mean_error_mm"] == pytest.approx(50, abs=1e-3)
    assert (neck["p_at_10cm"], neck["frames"], neck["missing"]) == (4 / 5, 5, 1)
    assert wrist["mean_error_mm"] == pytest.approx(50, abs=1e-3)
    assert (wrist["p_at_10cm"], wrist["frames"], wrist["missing"]) == (3 / 4, 4, 1)
    assert per_joint["right_ankle"] == {
        "mean_error_mm": None, "p_at_10cm": None, "frames": 0, "missing": 0,
    }  # fmt: skip


def test_run_evaluate_prints_strict_json_and_a_table(recording_path: Path, tmp_path: Path) -> None:
    result_path = tmp_path / "result.npz"
    save_result(result_path, offset_result(recording_path))

    def no_nan(constant: str) -> None:
        raise AssertionError(f"{constant} is not JSON")

    metrics = json.loads(run_evaluate(result_path, recording_path, as_json=True), parse_constant=no_nan)
    assert {"mean_error_mm", "p_at_10cm", "per_joint", "frames", "fps"} <= set(metrics)
    assert metrics["mean_error_mm"] == pytest.approx(EXPECTED_MEAN_MM, abs=1e-3)
    assert metrics["per_joint"]["right_ankle"]["mean_error_mm"] is None

    text = run_evaluate(result_path, recording_path, as_json=False)
    lines = text.splitlines()
    assert len(lines) == 1 + 16 + 1
    assert lines[1 + HEAD].split() == ["head", "150.0", "0.0%", "5", "1"]
    assert lines[1 + RIGHT_ANKLE].split() == ["right_ankle", "-", "-", "0", "0"]
    assert lines[-1] == format_report(metrics).splitlines()[-1]
    assert "mean error 56.8 mm" in lines[-1] and "P@10cm 74.3%" in lines[-1]
    assert "60.0 fps (median 66.7)" in lines[-1]


def test_perfect_estimates_score_zero_and_one(recording_path: Path) -> None:
    gt = gt_in_vocabulary(load_recording(recording_path))
    metrics = evaluate(make_result(joints=gt), load_recording(recording_path))
    assert metrics["mean_error_mm"] == 0.0 and metrics["p_at_10cm"] == 1.0
    assert metrics["missing"] == 0


def test_a_partly_nan_estimate_is_a_miss(recording_path: Path) -> None:
    joints = gt_in_vocabulary(load_recording(recording_path))
    joints[0, HEAD, 0] = np.nan
    metrics = evaluate(make_result(joints=joints), load_recording(recording_path))
    assert metrics["missing"] == 1 and metrics["per_joint"]["head"]["missing"] == 1
    assert metrics["p_at_10cm"] == pytest.approx(73 / 74) and metrics["mean_error_mm"] == 0.0


def test_nothing_estimated_scores_zero_without_a_mean(recording_path: Path) -> None:
    metrics = evaluate(make_result(), load_recording(recording_path))
    assert metrics["mean_error_mm"] is None and metrics["p_at_10cm"] == 0.0
    assert metrics["missing"] == 74


def test_refuses_mismatched_frames_and_recordings_without_ground_truth(
    recording_path: Path, tmp_path: Path
) -> None:
    with pytest.raises(EvaluationError, match=f"result has {T + 1} frames but recording .* has {T}"):
        evaluate(make_result(T + 1), load_recording(recording_path))
    bare = make_recording(tmp_path / "bare.npz", gt=False)
    with pytest.raises(EvaluationError, match="no ground truth; evaluate needs .*gt_joints") as info:
        evaluate(make_result(), load_recording(bare))
    assert str(bare) in str(info.value) and "\n" not in str(info.value)


def test_refuses_ground_truth_that_is_all_nan(tmp_path: Path) -> None:
    path = tmp_path / "unknown.npz"
    save_recording(
        path, np.zeros((T, H, W), np.uint16), Intrinsics(5, 5, 2, 1.5, W, H), np.arange(T) / 30.0,
        {"sensor": "test", "fps": 30, "source": "test"},
        gt_joints=np.full((T, 1, 3), np.nan, np.float32), gt_joint_names=["head"],
    )  # fmt: skip
    with pytest.raises(EvaluationError, match="every ground-truth position"):
        evaluate(make_result(), load_recording(path))


# Result files.


def full_result() -> TrackResult:
    rng = np.random.default_rng(1)
    joints = rng.normal(size=(T, 16, 3)).astype(np.float32)
    joints[NO_ESTIMATE_FRAME] = np.nan
    return make_result(
        joints=joints,
        frame_seconds=rng.uniform(0, 0.1, T),
        state=rng.normal(size=(T, 9)).astype(np.float32),
        log_likelihood=rng.normal(size=T).astype(np.float32),
        extras={"confidence": rng.uniform(size=T).astype(np.float32), "lost": np.arange(T) == 2},
    )


def test_result_round_trip_keeps_every_array(tmp_path: Path) -> None:
    path = tmp_path / "result.npz"
    saved = full_result()
    save_result(path, saved)
    loaded = load_result(path)
    assert len(loaded) == T and loaded.joint_names == JOINT_NAMES
    for key in ("joints", "frame_seconds", "state", "log_likelihood"):
        got, want = getattr(loaded, key), getattr(saved, key)
        assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)
        assert not got.flags.writeable
    assert json.loads(loaded.params) == {"iterations": 3}
    assert set(loaded.extras) == {"confidence", "lost"}
    assert loaded.extras["lost"].dtype == bool and np.array_equal(loaded.extras["lost"], saved.extras["lost"])
    with np.load(path, allow_pickle=False) as raw:
        assert sorted(raw.files) == sorted(
            ["joints", "joint_names", "frame_seconds", "state", "log_likelihood", "params",
             "confidence", "lost"]
        )  # fmt: skip
        assert raw["joints"].dtype == np.float32 and raw["joints"].shape == (T, 16, 3)
        assert raw["frame_seconds"].dtype == np.float64
        assert raw["joint_names"].dtype.kind == "U" and tuple(raw["joint_names"]) == JOINT_NAMES
        assert raw["params"].shape == () and raw["params"].dtype.kind == "U"


def test_result_casts_float_like_inputs() -> None:
    result = make_result(
        joints=np.zeros((T, 16, 3)), frame_seconds=[0] * T, state=np.zeros((T, 2)),
        log_likelihood=list(range(T)), joint_names=list(JOINT_NAMES),
    )  # fmt: skip
    assert result.joints.dtype == np.float32 and result.frame_seconds.dtype == np.float64
    assert result.state.dtype == np.float32 and result.log_likelihood.dtype == np.float32
    assert result.joint_names == JOINT_NAMES


# Each invalid TrackResult, and a word its message must contain.
BAD_RESULTS = {
    "joints shape": ({"joints": np.zeros((T, 15, 3), np.float32)}, "(T, 16, 3)"),
    "joints rank": ({"joints": np.zeros((T, 48), np.float32)}, "joints"),
    "joints text": ({"joints": np.full((T, 16, 3), "x")}, "float32"),
    "joints infinite": ({"joints": np.full((T, 16, 3), np.inf, np.float32)}, "infinite"),
    "no frames": ({"joints": np.zeros((0, 16, 3), np.float32)}, "0 frames"),
    "names order": ({"joint_names": tuple(reversed(JOINT_NAMES))}, "vocabulary"),
    "seconds rows": ({"frame_seconds": np.zeros(T - 1)}, "frame_seconds"),
    "seconds negative": ({"frame_seconds": np.full(T, -1.0)}, "frame_seconds"),
    "seconds nan": ({"frame_seconds": np.full(T, np.nan)}, "frame_seconds"),
    "state rank": ({"state": np.zeros(T, np.float32)}, "(T, D)"),
    "state rows": ({"state": np.zeros((T + 1, 3), np.float32)}, "state"),
    "log_likelihood rows": ({"log_likelihood": np.zeros(2, np.float32)}, "log_likelihood"),
    "params not json": ({"params": "{iterations: 3"}, "JSON"),
    "params a list": ({"params": "[1, 2]"}, "object"),
    "params a dict": ({"params": {"iterations": 3}}, "json.dumps"),
    "extra clash": ({"extras": {"joints": np.zeros(T)}}, "clashes"),
    "extra odd name": ({"extras": {"a/b": np.zeros(T)}}, "a/b"),
    "extra object": ({"extras": {"notes": np.array([{}], dtype=object)}}, "pickling"),
}


@pytest.mark.parametrize("case", BAD_RESULTS)
def test_invalid_result_gives_one_clear_sentence(case: str) -> None:
    changes, word = BAD_RESULTS[case]
    with pytest.raises(ResultError) as info:
        make_result(**changes)
    message = str(info.value)
    assert word in message and "\n" not in message and message.endswith(".")


def write_raw(path: Path, **changes: Any) -> Path:
    """A result file with `changes` applied (None deletes a key), bypassing every check."""
    result = full_result()
    arrays: dict[str, Any] = {
        "joints": result.joints, "joint_names": np.array(JOINT_NAMES),
        "frame_seconds": result.frame_seconds, "state": result.state,
        "log_likelihood": result.log_likelihood, "params": np.array(result.params),
    }  # fmt: skip
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(path, **arrays)
    return path


BAD_FILES = {
    "no joints": ({"joints": None}, "joints"),
    "no params": ({"params": None}, "params"),
    "float64 joints": ({"joints": np.zeros((T, 16, 3))}, "float32"),
    "float32 seconds": ({"frame_seconds": np.zeros(T, np.float32)}, "float64"),
    "names as bytes": ({"joint_names": np.array(JOINT_NAMES, dtype=np.bytes_)}, "unicode"),
    "params 1-d": ({"params": np.array(["{}"])}, "0-d"),
    "short state": ({"state": np.zeros((T - 1, 3), np.float32)}, "state"),
}


@pytest.mark.parametrize("case", BAD_FILES)
def test_malformed_result_file_gives_one_clear_sentence(tmp_path: Path, case: str) -> None:
    changes, word = BAD_FILES[case]
    path = write_raw(tmp_path / "bad.npz", **changes)
    with pytest.raises(ResultError) as info:
        load_result(path)
    message = str(info.value)
    assert word in message and str(path) in message
    assert "\n" not in message and message.endswith(".")


def test_missing_folder_and_foreign_result_files(tmp_path: Path) -> None:
    with pytest.raises(ResultError, match="does not exist"):
        load_result(tmp_path / "nope.npz")
    with pytest.raises(ResultError, match="folder"):
        load_result(tmp_path)
    text = tmp_path / "notes.npz"
    text.write_text("hello, not a zip")
    with pytest.raises(ResultError, match="not an .npz"):
        load_result(text)


def test_truncated_result_is_reported_as_damaged(tmp_path: Path) -> None:
    path = tmp_path / "result.npz"
    save_result(path, full_result())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ResultError, match="damaged or truncated"):
        load_result(path)


def test_pickled_result_arrays_are_refused_without_unpickling(tmp_path: Path) -> None:
    mark = tmp_path / "unpickled"
    path = write_raw(tmp_path / "evil.npz", params=np.array([LeavesAMark(mark)], dtype=object))
    with pytest.raises(ResultError, match="'params' as a pickled"):
        load_result(path)
    assert not mark.exists()


def test_failed_result_save_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "result.npz"
    save_result(path, full_result())
    before = path.read_bytes()

    def disk_full(file: Any, array: Any, **kwargs: Any) -> None:
        file.write(b"half an array")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np.lib.format, "write_array", disk_full)
    with pytest.raises(ResultError, match="free space"):
        save_result(path, full_result())
    with pytest.raises(ResultError):
        save_result(tmp_path / "new.npz", full_result())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]
    assert path.read_bytes() == before

    def interrupted(file: Any, array: Any, **kwargs: Any) -> None:
        file.write(b"PK\x03\x04")
        raise KeyboardInterrupt

    monkeypatch.setattr(np.lib.format, "write_array", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_result(path, full_result())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.npz"]
    assert path.read_bytes() == before


def test_save_into_a_missing_folder_is_one_sentence(tmp_path: Path) -> None:
    with pytest.raises(ResultError, match="folder exists"):
        save_result(tmp_path / "missing" / "result.npz", full_result())
