"""The real-Kinect detection benchmark: recall and precision arithmetic, the readings of Kinect's
joints (surface offset, the tracker's anchors), the tables, refusals on the command line, and
(where the UTD-MHAD sequences are present) one sequence seen as the tracker sees it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED

from tracker.bench.__main__ import main
from tracker.bench.detect_kinect import (
    SETS,
    Reading,
    _pooled,
    frame_counts,
    markdown,
    median_offsets,
    readings,
    references,
    scores,
    sequence_frames,
)
from tracker.io.formats.utd_mhad import KINECT_JOINTS
from tracker.observe.detect import LABELS, Detection
from tracker.params import TrackerParams

UTD = SHARED / "realdata" / "utd_mhad_s1"
AS_IS = Reading(dict.fromkeys(LABELS, 0.0))
J = KINECT_JOINTS.index


def _det(label: str, position: tuple[float, float, float], score: float = 0.9) -> Detection:
    return Detection(label, position, score, (0, 0), (0.0, -1.0), 1.0)


def _kinect(**joints: tuple[float, float, float]) -> np.ndarray:
    """A (20, 3) Kinect skeleton with only the given joints known."""
    out = np.full((len(KINECT_JOINTS), 3), np.nan)
    for name, p in joints.items():
        out[J(name)] = p
    return out


def test_the_readings_take_their_lengths_from_the_tracker_s_anchors() -> None:
    ways = readings()
    assert ways["surface"] == Reading({"head": 0.05, "hand": 0.03, "foot": 0.03})
    assert ways["anchor"].surface_m == ways["surface"].surface_m
    assert ways["anchor"].head_beyond_m == pytest.approx(0.08)
    assert ways["anchor"].hand_span_m == pytest.approx(0.18)
    assert ways["joint"] == AS_IS


def test_a_joint_is_compared_after_moving_it_towards_the_camera() -> None:
    # Kinect's head centre 2 m straight ahead; the head's surface is seen 5 cm nearer.
    kinect = _kinect(head=(0.0, 0.0, 2.0))
    surface = Reading({"head": 0.05, "hand": 0.03, "foot": 0.03})
    on_surface = [_det("head", (0.0, 0.0, 1.86))]  # 14 cm in front of the centre, 9 cm of the surface
    assert list(frame_counts(on_surface, references(kinect, surface))["head"]) == [1, 1, 1, 1]
    assert list(frame_counts(on_surface, references(kinect, AS_IS))["head"]) == [1, 0, 1, 0]
    behind = [_det("head", (0.0, 0.0, 2.08))]  # 8 cm behind the centre, 13 cm behind the surface
    assert list(frame_counts(behind, references(kinect, surface))["head"]) == [1, 0, 1, 0]
    assert list(frame_counts(behind, references(kinect, AS_IS))["head"]) == [1, 1, 1, 1]
    # Off the optical axis the move is along the ray to the camera, not along z.
    oblique = np.array([1.0, 0.0, 1.0])
    seen = oblique - 0.05 * oblique / math.sqrt(2.0) + [0.0, 0.0995, 0.0]
    counts = frame_counts([_det("head", tuple(seen))], references(_kinect(head=tuple(oblique)), surface))
    assert list(counts["head"]) == [1, 1, 1, 1]


def test_the_anchor_reading_puts_the_head_above_its_centre_and_a_hand_on_its_span() -> None:
    kinect = _kinect(head=(0.0, -0.5, 2.0), shoulder_center=(0.0, -0.3, 2.0),
                     left_wrist=(0.3, 0.0, 2.0), left_hand=(0.38, 0.0, 2.0), right_foot=(0.1, 1.0, 2.0))
    anchor = Reading({"head": 0.05, "hand": 0.03, "foot": 0.03}, head_beyond_m=0.08, hand_span_m=0.18)
    places = references(kinect, anchor)
    head = np.array([0.0, -0.58, 2.0])  # 8 cm beyond the head, away from the shoulder centre
    np.testing.assert_allclose(places["head"][0, 0], head * (1 - 0.05 / np.linalg.norm(head)))
    hand = places["hand"][0]  # from the wrist 18 cm through the hand joint, then moved
    assert np.linalg.norm(hand[1] - hand[0]) == pytest.approx(0.18, abs=0.003)
    assert abs(hand[1, 1] - hand[0, 1]) < 1e-9 and abs(hand[1, 2] - hand[0, 2]) < 0.001
    assert np.isnan(places["hand"][1]).all() and np.isnan(places["foot"][0]).all()
    assert np.isfinite(places["foot"][1]).all()
    # A fingertip detection 16 cm past the wrist is on the span, 8 cm past Kinect's hand joint.
    tip = [_det("hand", tuple(hand[0] + [0.16, 0.0, 0.0]))]
    assert list(frame_counts(tip, places)["hand"]) == [1, 1, 1, 1]
    assert list(frame_counts(tip, references(kinect, AS_IS))["hand"]) == [1, 1, 1, 1]
    far_tip = [_det("hand", tuple(hand[0] + [0.27, 0.0, 0.0]))]
    assert list(frame_counts(far_tip, places)["hand"]) == [1, 1, 1, 1]  # 9 cm past the span's end
    as_is = references(kinect, AS_IS)
    assert list(frame_counts(far_tip, as_is)["hand"]) == [1, 0, 1, 0]  # 19 cm from the hand joint


def test_recall_counts_joints_and_precision_counts_detections() -> None:
    # Two hands 40 cm apart (one Kinect lost in the second frame); the head never detected.
    hands = {"left_hand": (-0.2, 0.0, 2.0), "right_hand": (0.2, 0.0, 2.0)}
    frames = [
        ([_det("hand", (-0.2, 0.05, 2.0)), _det("hand", (-0.15, 0.0, 2.0)), _det("foot", (0.2, 0.0, 2.0))],
         _kinect(head=(0.0, -0.5, 2.0), **hands)),
        ([_det("hand", (0.6, 0.0, 2.0)), _det("hand", (0.2, 0.0, 2.0), score=0.3)],
         _kinect(head=(0.0, -0.5, 2.0), left_hand=hands["left_hand"])),
    ]  # fmt: skip
    got = scores(frames, AS_IS)
    # Frame 1: the left hand found (twice), the right not; frame 2: one hand far off, one below
    # the min_score, on the right hand Kinect lost.
    assert {k: got["hand"][k] for k in ("joints", "found", "detections", "right")} == \
        {"joints": 3, "found": 1, "detections": 4, "right": 2}
    assert got["hand"]["recall"] == pytest.approx(1 / 3) and got["hand"]["precision"] == 0.5
    assert got["head"]["recall"] == 0.0 and math.isnan(got["head"]["precision"])
    # A foot detection with no foot joint: a detection, not a right one; no joints, no recall.
    assert got["foot"]["detections"] == 1 and got["foot"]["right"] == 0 and math.isnan(got["foot"]["recall"])
    kept = scores(frames, AS_IS, min_score=0.5)
    assert kept["hand"]["detections"] == 3 and kept["hand"]["right"] == 2


def test_offsets_are_taken_from_the_place_and_ignore_weak_detections() -> None:
    kinect = _kinect(head=(0.0, 0.0, 2.0), left_hand=(-0.2, 0.0, 2.0), right_hand=(0.2, 0.0, 2.0))
    frames = [([_det("head", (0.0, -0.1, 1.9)), _det("hand", (0.25, 0.0, 2.0)),
                _det("hand", (0.0, 0.0, 1.0), score=0.2)], kinect),
              ([_det("head", (0.0, -0.06, 1.95))], kinect)]  # fmt: skip
    got = median_offsets(frames, Reading({"head": 0.05, "hand": 0.0, "foot": 0.0}), min_score=0.5)
    np.testing.assert_allclose(got["head"], [0.0, -0.08, -0.025], atol=1e-12)
    np.testing.assert_allclose(got["hand"], [0.05, 0.0, 0.0], atol=1e-12)  # from the nearer, right hand
    assert got["foot"] is None


def test_the_tables_pool_counts_not_rates() -> None:
    frames_a = [([_det("head", (0.0, 0.0, 2.0))], _kinect(head=(0.0, 0.0, 2.0)))]
    frames_b = [([], _kinect(head=(0.0, 0.0, 2.0)))] * 3
    ways = {"surface": AS_IS, "anchor": AS_IS, "joint": AS_IS}
    rows = [{"sequence": name, "frames": 3 * len(f), "scored": len(f), "lag": 2, "detect_ms": 10.0,
             "scores": {w: {key: scores(f, r) for key in SETS} for w, r in ways.items()},
             "extrema": {w: scores(f, r) for w, r in ways.items()}}
            for name, f in (("a1_s1_t1", frames_a), ("a2_s1_t1", frames_b))]  # fmt: skip
    overall = {w: {key: _pooled(rows, w, key) for key in SETS} for w in ways}
    extrema = {w: _pooled(rows, w, None) for w in ways}
    assert overall["surface"]["all"]["head"]["recall"] == 0.25
    assert overall["surface"]["all"]["head"]["precision"] == 1.0
    offsets = {w: {"head": [0.0, -0.07, -0.1], "hand": None, "foot": None} for w in ways}
    out = {"every": 3, "radius_m": 0.1, "min_score": 0.5, "model": "m", "work_width": 176, "rows": rows,
           "lag": None, "readings": {w: vars(r) for w, r in readings().items()}, "overall": overall,
           "offset_m": offsets, "extrema": extrema}
    text = markdown(out)
    assert "| surface | tracked | 0.250 | 1.000 | 1 / 4 |" in text
    assert "| a1_s1_t1 | 1 | 2 | 1.00 / 1.00 |" in text and "| a2_s1_t1 | 3 | 2 | 0.00 / nan |" in text
    assert "skeleton frame i - lag" in text and "lag 1 in every" in markdown({**out, "lag": 1})
    assert "4 frames scored" in text and "head 5 cm" in text and "8 cm beyond" in text
    assert "- anchor: head (0, -70, -100), hand none" in text
    assert "- surface: head 0.250, hand nan, foot nan" in text


def test_the_command_refuses_what_it_cannot_use_in_one_line(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture) -> None:
    out = ["--no-docs", "--out-dir", str(tmp_path / "out")]
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *out]) == 2
    (tmp_path / "Depth").mkdir()
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *out]) == 2  # no sequences in it
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), "--every", "0", *out]) == 2
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), "--skeleton-lag", "-1", *out]) == 2
    (tmp_path / "Depth" / "a1_s1_t1_depth.mat").write_bytes(b"")
    model = ["--model", str(tmp_path / "m.yml.gz")]
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *model, *out]) == 2
    (tmp_path / "m.yml.gz").write_bytes(b"")  # no m.json beside it
    assert main(["detect-kinect", "--kinect-dir", str(tmp_path), *model, *out]) == 2
    errors = capsys.readouterr().err.splitlines()
    assert len(errors) == 6 and all(e.startswith("error: ") for e in errors), errors


def test_a_real_sequence_is_detected_at_the_working_resolution() -> None:
    src = UTD / "Depth" / "a1_s1_t1_depth.mat"
    if not src.is_file():
        pytest.skip(f"no UTD-MHAD sequences at {UTD}")
    run = sequence_frames(src, 20, None, TrackerParams(), lag=0)
    frames, candidates = run.frames, run.candidates
    assert len(frames) == len(candidates) == math.ceil(run.n_frames / 20) and run.detect_s > 0
    assert run.lag == 0 and sequence_frames(src, 20, None, TrackerParams()).lag in (1, 2)
    # Every extremum stands for every label; the detections are among them.
    extrema = {d.position for d in candidates[0][0]}
    assert len(candidates[0][0]) == 3 * len(extrema) and {d.position for d in frames[0][0]} <= extrema
    detections, kinect = frames[0]
    assert kinect.shape == (20, 3) and 1.5 < kinect[J("head"), 2] < 4.0
    # The detector saw the reduced 160x120 frame: its pixels are within it.
    assert detections and all(0 <= d.pixel[0] < 160 and 0 <= d.pixel[1] < 120 for d in detections)

