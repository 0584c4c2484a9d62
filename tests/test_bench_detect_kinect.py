"""The real-Kinect detection benchmark: recall and precision arithmetic, the surface offset, the
tables, and (where the UTD-MHAD sequences are present) one sequence seen as the tracker sees it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED

from tracker.bench.__main__ import main
from tracker.bench.detect_kinect import (
    _pooled,
    frame_counts,
    markdown,
    median_offsets,
    scores,
    sequence_frames,
    surface_offsets,
)
from tracker.observe.detect import LABELS, Detection
from tracker.params import TrackerParams

UTD = SHARED / "realdata" / "utd_mhad_s1"
NONE = dict.fromkeys(LABELS, 0.0)


def _det(label: str, position: tuple[float, float, float], score: float = 0.9) -> Detection:
    return Detection(label, position, score, (0, 0), (0.0, -1.0), 1.0)


def _reference(head: list, hands: list, feet: list | None = None) -> dict[str, np.ndarray]:
    return {"head": np.array(head, float).reshape(-1, 3), "hand": np.array(hands, float).reshape(-1, 3),
            "foot": np.array(feet or [[np.nan] * 3] * 2, float)}  # fmt: skip


def test_the_surface_offsets_are_the_tracker_s_anchors() -> None:
    assert surface_offsets() == {"head": 0.05, "hand": 0.03, "foot": 0.03}


def test_a_joint_is_compared_after_moving_it_towards_the_camera() -> None:
    # Kinect's head centre 2 m straight ahead; the head's surface is seen 5 cm nearer.
    reference = _reference([[0.0, 0.0, 2.0]], [[np.nan] * 3] * 2)
    surface = {"head": 0.05, "hand": 0.03, "foot": 0.03}
    on_surface = [_det("head", (0.0, 0.0, 1.86))]  # 14 cm in front of the centre, 9 cm of the surface
    assert list(frame_counts(on_surface, reference, surface)["head"]) == [1, 1, 1, 1]
    assert list(frame_counts(on_surface, reference, NONE)["head"]) == [1, 0, 1, 0]
    behind = [_det("head", (0.0, 0.0, 2.08))]  # 8 cm behind the centre, 13 cm behind the surface
    assert list(frame_counts(behind, reference, surface)["head"]) == [1, 0, 1, 0]
    assert list(frame_counts(behind, reference, NONE)["head"]) == [1, 1, 1, 1]
    # Off the optical axis the move is along the ray to the camera, not along z.
    oblique = _reference([[1.0, 0.0, 1.0]], [[np.nan] * 3] * 2)
    moved = 0.05 * np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    seen = [_det("head", tuple(np.array([1.0, 0.0, 1.0]) - moved + [0.0, 0.0995, 0.0]))]
    assert list(frame_counts(seen, oblique, surface)["head"]) == [1, 1, 1, 1]


def test_recall_counts_joints_and_precision_counts_detections() -> None:
    # Two hands 40 cm apart (one Kinect lost in the second frame); the head never detected.
    left, right = [-0.2, 0.0, 2.0], [0.2, 0.0, 2.0]
    frames = [
        ([_det("hand", (-0.2, 0.05, 2.0)), _det("hand", (-0.15, 0.0, 2.0)), _det("foot", (0.2, 0.0, 2.0))],
         _reference([[0.0, -0.5, 2.0]], [left, right])),
        ([_det("hand", (0.6, 0.0, 2.0)), _det("hand", (0.2, 0.0, 2.0), score=0.3)],
         _reference([[0.0, -0.5, 2.0]], [left, [np.nan] * 3])),
    ]  # fmt: skip
    got = scores(frames, NONE)
    # Frame 1: the left hand found (twice), the right not; frame 2: one hand far off, one below
    # the min_score, on the right hand Kinect lost.
    assert {k: got["hand"][k] for k in ("joints", "found", "detections", "right")} == \
        {"joints": 3, "found": 1, "detections": 4, "right": 2}
    assert got["hand"]["recall"] == pytest.approx(1 / 3) and got["hand"]["precision"] == 0.5
    assert got["head"]["recall"] == 0.0 and math.isnan(got["head"]["precision"])
    # A foot detection with no foot joint: a detection, not a right one; no joints, no recall.
    assert got["foot"]["detections"] == 1 and got["foot"]["right"] == 0 and math.isnan(got["foot"]["recall"])
    kept = scores(frames, NONE, min_score=0.5)
    assert kept["hand"]["detections"] == 3 and kept["hand"]["right"] == 2


def test_the_tables_pool_counts_not_rates() -> None:
    frames_a = [([_det("head", (0.0, 0.0, 2.0))], _reference([[0.0, 0.0, 2.0]], [[np.nan] * 3] * 2))]
    frames_b = [([], _reference([[0.0, 0.0, 2.0]], [[np.nan] * 3] * 2))] * 3
    rows = [{"sequence": name, "frames": 3 * len(f), "scored": len(f), "detect_ms": 10.0,
             **{key: scores(f, NONE) for key in ("all", "tracked", "all_raw", "tracked_raw")}}
            for name, f in (("a1_s1_t1", frames_a), ("a2_s1_t1", frames_b))]  # fmt: skip
    overall = {key: _pooled(rows, key) for key in ("all", "tracked", "all_raw", "tracked_raw")}
    assert overall["all"]["head"]["recall"] == 0.25 and overall["all"]["head"]["precision"] == 1.0
    out = {"every": 3, "radius_m": 0.1, "min_score": 0.5, "surface_m": surface_offsets(), "model": "m",
           "work_width": 176, "rows": rows, "overall": overall,
           "offset_m": {"head": [0.0, -0.07, -0.1], "hand": None, "foot": None}}  # fmt: skip
    text = markdown(out)
    assert "| tracked | yes | 0.250 | 1.000 | 1 / 4 |" in text
    assert "| a1_s1_t1 | 1 | 1.00 / 1.00 |" in text and "| a2_s1_t1 | 3 | 0.00 / nan |" in text
    assert "4 frames scored" in text and "head 5 cm" in text and "head (0, -70, -100), hand none" in text


def test_offsets_are_taken_from_the_moved_joint_and_ignore_weak_detections() -> None:
    reference = _reference([[0.0, 0.0, 2.0]], [[-0.2, 0.0, 2.0], [0.2, 0.0, 2.0]])
    frames = [([_det("head", (0.0, -0.1, 1.9)), _det("hand", (0.25, 0.0, 2.0)),
                _det("hand", (0.0, 0.0, 1.0), score=0.2)], reference),
              ([_det("head", (0.0, -0.06, 1.95))], reference)]  # fmt: skip
    got = median_offsets(frames, {"head": 0.05, "hand": 0.0, "foot": 0.0}, min_score=0.5)
    np.testing.assert_allclose(got["head"], [0.0, -0.08, -0.025], atol=1e-12)
    np.testing.assert_allclose(got["hand"], [0.05, 0.0, 0.0], atol=1e-12)  # from the nearer, right hand
    assert got["foot"] is None


def test_a_real_sequence_is_detected_at_the_working_resolution() -> None:
    src = UTD / "Depth" / "a1_s1_t1_depth.mat"
    if not src.is_file():
        pytest.skip(f"no UTD-MHAD sequences at {UTD}")
    frames, n, seconds = sequence_frames(src, 20, None, TrackerParams())
    assert len(frames) == math.ceil(n / 20) and seconds > 0
    detections, reference = frames[0]
    assert reference["head"].shape == (1, 3) and reference["hand"].shape == (2, 3)
    assert np.isfinite(reference["head"]).all() and 1.5 < reference["head"][0, 2] < 4.0
    # The detector saw the reduced 160x120 frame: its pixels are within it.
    assert all(0 <= d.pixel[0] < 160 and 0 <= d.pixel[1] < 120 for d in detections)


def test_the_command_refuses_what_it_cannot_use_in_one_line(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture) -> None:
    out = ["--no-docs", "--out-dir", str(tmp_path / "out")]
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *out]) == 2
    (tmp_path / "Depth").mkdir()
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *out]) == 2  # no sequences in it
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), "--every", "0", *out]) == 2
    (tmp_path / "Depth" / "a1_s1_t1_depth.mat").write_bytes(b"")
    model = ["--model", str(tmp_path / "m.yml.gz")]
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *model, *out]) == 2
    (tmp_path / "m.yml.gz").write_bytes(b"")  # no m.json beside it
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *model, *out]) == 2
    errors = capsys.readouterr().err.splitlines()
    assert len(errors) == 5 and all(e.startswith("error: ") for e in errors), errors
