"""Camera set-up: floor, height, tilt and roll from the first frames; turned images; floor frame."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import RECORDINGS, SHARED

from tracker.bench.setups import still_recording
from tracker.bench.synth import Scene, SensorModel
from tracker.io.formats.convert import convert
from tracker.io.recording import JOINT_NAMES, Intrinsics, Recording, load_recording
from tracker.observe.camera_setup import (
    estimate_setup,
    turn_images,
    turn_intrinsics,
    turn_matrix,
    turned_recording,
)
from tracker.observe.preprocess import preprocess

SENSOR = SensorModel(supersample=1)  # quick: the estimate does not need mixed edge pixels
SETUPS = [  # height (m), tilt down (deg), quarter turns clockwise, subject distance (m)
    (1.0, 0.0, 0, 3.2),
    (0.5, -5.0, 0, 3.5),
    (2.5, 30.0, 0, 2.8),
    (1.0, 0.0, 1, 3.0),
    (2.0, 20.0, 1, 3.0),
    (1.2, 10.0, 3, 3.0),
]


def _recording(tmp_path: Path, height: float, tilt: float, turns: int, distance: float) -> Recording:
    scene = Scene(camera_height_m=height, camera_tilt_deg=tilt, subject_distance_m=distance,
                  wall_distance_m=4.8)  # fmt: skip
    path = tmp_path / "still.npz"
    still_recording(path, scene, 3, seed=1, turns=turns, sensor=SENSOR, fine=False)
    return load_recording(path)


@pytest.mark.parametrize(("height", "tilt", "turns", "distance"), SETUPS)
def test_height_tilt_and_roll_are_recovered(tmp_path: Path, height: float, tilt: float, turns: int,
                                            distance: float) -> None:  # fmt: skip
    setup = estimate_setup(_recording(tmp_path, height, tilt, turns, distance), n_frames=3)
    assert setup is not None and setup.frames == 3
    assert abs(setup.height_m - height) < 0.05, setup.height_m
    assert abs(setup.tilt_deg - tilt) < 2.0, setup.tilt_deg
    roll_error = (setup.roll_deg - 90.0 * turns + 180.0) % 360.0 - 180.0
    assert abs(roll_error) < 2.0, setup.roll_deg
    assert setup.quarter_turns == turns


def test_the_floor_frame_stands_the_subject_up_below_the_camera(tmp_path: Path) -> None:
    rec = _recording(tmp_path, 2.0, 20.0, 1, 3.0)
    setup = estimate_setup(rec, n_frames=3)
    floor = setup.to_floor(rec.frame(0).gt_joints)
    assert np.allclose(setup.to_floor(np.zeros(3)), [0.0, setup.height_m, 0.0])
    ankle, head = floor[JOINT_NAMES.index("left_ankle")], floor[JOINT_NAMES.index("head")]
    assert 0.03 < ankle[1] < 0.15 and 1.45 < head[1] < 1.75, (ankle, head)
    assert -3.1 < ankle[2] < -2.7 and abs(ankle[0]) < 0.3, ankle  # in front of the camera: -z
    # Camera-frame joints are left as they are.
    assert rec.frame(0).gt_joints[JOINT_NAMES.index("head"), 2] > 2.5


def test_turned_images_intrinsics_and_points_agree() -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 4.0, (6, 9))
    k = Intrinsics(10.0, 12.0, 4.2, 2.7, 9, 6)
    for turns in (1, 2, 3, -1):
        turned_k = turn_intrinsics(k, turns)
        points = k.backproject(depth)
        expected = turn_images(np.moveaxis(points, -1, 0), turns)
        expected = np.moveaxis(expected, 0, -1) @ turn_matrix(turns).T
        np.testing.assert_allclose(turned_k.backproject(turn_images(depth, turns)), expected, atol=1e-9)
    rec = Recording(depth=np.zeros((2, 6, 9), np.uint16), intrinsics=k, timestamps=np.arange(2.0),
                    meta={}, gt_joints=rng.normal(size=(2, 16, 3)).astype(np.float32),
                    gt_joint_names=JOINT_NAMES)  # fmt: skip
    back = turned_recording(turned_recording(rec, 1), -1)
    assert back.intrinsics == k
    np.testing.assert_allclose(back.gt_joints, rec.gt_joints, atol=1e-6)


def test_no_floor_in_view_gives_no_setup() -> None:
    k = Intrinsics(100.0, 100.0, 20.0, 15.0, 40, 30)
    rec = Recording(depth=np.zeros((3, 30, 40), np.uint16), intrinsics=k, timestamps=np.arange(3.0), meta={})
    assert estimate_setup(rec) is None


def test_the_command_prints_the_setup_and_writes_floor_frame_joints(tmp_path: Path, capsys) -> None:
    from tracker.__main__ import main
    from tracker.io.results import TrackResult, save_result

    scene = Scene(camera_height_m=1.5, camera_tilt_deg=12.0, subject_distance_m=3.0, wall_distance_m=4.8)
    still_recording(tmp_path / "rec.npz", scene, 3, seed=2, sensor=SENSOR, fine=False)
    rec = load_recording(tmp_path / "rec.npz")
    joints = rec.gt_joints.copy()
    joints[1] = np.nan  # a frame without an estimate
    result = TrackResult(joints=joints, frame_seconds=np.ones(3), state=np.zeros((3, 45)),
                         log_likelihood=np.zeros(3), params="{}")  # fmt: skip
    save_result(tmp_path / "res.npz", result)
    assert main(["camera", str(tmp_path / "rec.npz"), "--result", str(tmp_path / "res.npz"), "--out",
                 str(tmp_path / "floor.csv")]) == 0  # fmt: skip
    words = capsys.readouterr().out.split()
    assert words[0] == "camera" and abs(float(words[1]) - 1.5) < 0.05 and abs(float(words[7]) - 12.0) < 2.0
    lines = (tmp_path / "floor.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["frame", "time_s", "estimated"] and len(lines) == 4
    head_y = header.index("head_y")
    assert [line.split(",")[2] for line in lines[1:]] == ["1", "0", "1"]
    assert 1.45 < float(lines[1].split(",")[head_y]) < 1.75 and lines[2].split(",")[head_y] == ""
    assert main(["camera", str(tmp_path / "missing.npz")]) == 2


def test_track_turns_a_portrait_camera_upright_and_writes_the_floor_frame(tmp_path: Path, capsys) -> None:
    """`track` finds the quarter turn itself: the portrait recording is tracked as if upright
    (the start would otherwise fail), joints come back in its own camera frame."""
    from tracker.__main__ import main
    from tracker.evaluate.joints import evaluate
    from tracker.io.results import load_result

    rec = _recording(tmp_path, 1.0, 0.0, 1, 3.0)
    out, csv = tmp_path / "res.npz", tmp_path / "floor.csv"
    quick_start = tmp_path / "quick.json"  # no body fit, no limb restarts: the turn is what is tested
    quick_start.write_text(json.dumps({"init": {"fit_body": False, "limb_restarts": 0}}))
    assert main(["track", str(tmp_path / "still.npz"), "--out", str(out), "--floor-frame", str(csv),
                 "--params", str(quick_start), "--quiet"]) == 0  # fmt: skip
    words = capsys.readouterr().out.split()
    assert words[words.index("rolled") + 1] in ("89.9", "90.0", "90.1"), words
    result = load_result(out)
    assert int(result.extras["camera_turns"]) == 1
    assert evaluate(result, rec)["p_at_10cm"] > 0.9
    header, first = (line.split(",") for line in csv.read_text().splitlines()[:2])
    assert 1.45 < float(first[header.index("head_y")]) < 1.9


def _background_removed(rec: Recording, frames: int) -> list:
    """The first frames with everything but the subject zeroed, as a person-segmenting camera
    (Kinect's player mask) gives them."""
    out = []
    for i in range(frames):
        f = rec.frame(i)
        subject = preprocess(f).subject_mask
        out.append(replace(f, depth=np.where(subject, f.depth, 0.0).astype(np.float32)))
    return out


def test_a_view_with_its_background_removed_has_no_floor_and_no_turn() -> None:
    frames = _background_removed(load_recording(RECORDINGS / "walk.npz"), 4)
    for f in frames:
        pre = preprocess(f)
        assert pre.floor_plane is None  # no plane through the person's own front or legs
        assert pre.subject_mask.sum() >= 0.97 * np.count_nonzero(f.depth > 0)
    assert estimate_setup(frames) is None


def test_the_real_kinect_sequences_have_no_floor(tmp_path: Path) -> None:
    src = SHARED / "realdata" / "utd_mhad_s1" / "Depth"
    if not src.is_dir():
        pytest.skip(f"no UTD-MHAD sequences at {src}")
    for name in ("a24",):  # stand to sit: a floor was fitted through the person, by both, before
        convert(src / f"{name}_s1_t1_depth.mat", tmp_path / f"{name}.npz")
        rec = load_recording(tmp_path / f"{name}.npz")
        assert estimate_setup(rec) is None, name
        previous = None
        for i in range(0, len(rec), 3):
            f = rec.frame(i)
            previous = preprocess(f, previous=previous)
            assert previous.floor_plane is None, (name, i)
            assert previous.subject_mask.sum() >= 0.9 * np.count_nonzero(f.depth > 0), (name, i)
