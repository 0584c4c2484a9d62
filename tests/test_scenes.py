"""Hard scenes: their props where they should be, and the tracker through each of them.

The fast tests use the quick scenes (a subject swaying in place at half resolution, 2 to 14
frames, tracked with a small search budget); the `slow` ones track full-size scenes made from
motion clips with the default parameters.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tracker.bench.hard_scenes import SUBJECT, hard_scenes, make_scene_recording
from tracker.bench.scenes import frame_scores, main, run_scene_bench, scene_metrics
from tracker.bench.synth import (
    Box,
    Excursion,
    Props,
    Scene,
    SensorModel,
    box_depths,
    render_recording,
    sway_motion,
)
from tracker.io.recording import JOINT_NAMES, Intrinsics, Recording, load_recording, save_recording
from tracker.io.results import TrackResult
from tracker.model.body import BodyModel
from tracker.params import TrackerParams
from tracker.track import track_recording

# No limb restarts at the starts (tests/test_limb_poses.py covers them): the swaying subject's
# limbs are found without, and the two starts of each asserted scene cost half as much.
FAST = {"init": {"fit_body": False, "limb_restarts": 0}, "search": {"max_passes": 1, "max_hypotheses": 600}}
# The scenes whose scores are not asserted: the ICP solver (so both methods go through the scenes),
# a smaller budget (the start's searches too), no recovery.
LIGHT = {"init": {"fit_body": False, "limb_restarts": 0}, "render_processes": 1,
         "likelihood": {"downsample": 2, "mesh_faces": 1000},
         "search": {"method": "icp", "max_passes": 1, "max_hypotheses": 250, "local_budget": 1.0,
                    "recover_px": 0}}  # fmt: skip
FRAMES = {"walk_out": 14, "frame_gap": 10, "seated": 6}  # long enough for their events; the others 2
ACCURATE = ("walk_out", "frame_gap")  # the scenes whose scores are asserted get the larger budget
PELVIS = JOINT_NAMES.index("pelvis")


def frames_of(name: str) -> int:
    return FRAMES.get(name, 2)  # a start and a tracked frame


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Recording]:
    folder = tmp_path_factory.mktemp("scenes")
    out = {}
    for name in hard_scenes(6):
        n = frames_of(name)
        make_scene_recording(hard_scenes(n)[name], n, folder / f"{name}.npz")
        out[name] = load_recording(folder / f"{name}.npz")
    return out


@pytest.fixture(scope="module")
def tracked(recordings: dict[str, Recording]) -> dict[str, TrackResult]:
    def params(name: str) -> TrackerParams:
        if name not in ACCURATE:
            return TrackerParams.from_dict(LIGHT)
        return TrackerParams.from_dict(FAST).replace_path("search.method", "icp")  # as the debugger

    return {name: track_recording(rec, params(name)) for name, rec in recordings.items()}


# --- the scenes themselves -----------------------------------------------------------------


def test_a_box_is_drawn_at_its_front_face() -> None:
    camera = Intrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    scene = Scene(camera_height_m=1.0, camera_tilt_deg=0.0)
    box = Box(lateral_m=0.5, distance_m=3.0, width_m=0.4, height_m=1.2, depth_m=0.6, bottom_m=0.2)
    z = box_depths((box,), scene, camera)
    # Its front face at z = 2.7 m spans x from 0.3 to 0.7 m (camera right) and heights 0.2-1.4 m.
    u = camera.cx + camera.fx * 0.5 / 2.7
    v = camera.cy + camera.fy * (1.0 - 0.8) / 2.7
    assert z[round(v), round(u)] == pytest.approx(2.7)
    assert z[round(v), 10] == 0.0  # left of the box: nothing
    assert z[0, round(u)] == 0.0  # above its top
    assert np.count_nonzero(z) == pytest.approx(0.4 * 1.2 / 2.7**2 * 50 * 50, rel=0.15)


def test_an_excursion_leaves_and_comes_back() -> None:
    leave = Excursion(start=3, ramp=2, hold=2, lateral_m=2.0)
    assert leave.offsets(11).tolist() == [0, 0, 0, 1, 2, 2, 2, 1, 0, 0, 0]


def test_empty_props_draw_the_same_image(tmp_path: Path) -> None:
    sensor = SensorModel(width=44, height=36)
    scene = Scene(camera_tilt_deg=0.0)
    model = BodyModel(SUBJECT)  # the scenes' body: its meshes are built once for the module
    states = sway_motion(model, scene, 2)
    source = {"source": "test"}
    render_recording(model, states, scene, sensor, tmp_path / "a.npz", 5, source)
    render_recording(model, states, scene, sensor, tmp_path / "b.npz", 5, source, props=Props())
    a, b = load_recording(tmp_path / "a.npz"), load_recording(tmp_path / "b.npz")
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.gt_joints, b.gt_joints)
    assert "props" not in a.meta and b.meta["body_pixels"] == [int(v) for v in b.meta["body_pixels"]]
    assert min(b.meta["body_pixels"]) > 30


def test_the_quick_scenes_show_what_they_promise(recordings: dict[str, Recording], tmp_path: Path) -> None:
    body = {name: np.array(rec.meta["body_pixels"]) for name, rec in recordings.items()}
    # Out of view exactly while the excursion holds the subject away (frames 3 to 6 of 14).
    assert np.flatnonzero(body["walk_out"] == 0).tolist() == [3, 4, 5, 6]
    assert np.isnan(recordings["walk_out"].gt_joints[3:7]).all()
    assert np.isfinite(recordings["walk_out"].gt_joints[7:]).all()
    # The box in front hides a good part of the subject that the box behind leaves visible.
    assert body["legs_hidden"].mean() < 0.92 * body["box_behind"].mean()
    # Heavy noise: about 10% of the returns lost at random besides the usual losses.
    # Heavy noise: about 10% of the subject's returns lost at random (1% with the usual sensor).
    n = frames_of("noisy")
    quiet = replace(hard_scenes(n)["noisy"], sensor=SensorModel())
    make_scene_recording(quiet, n, tmp_path / "quiet.npz")
    subject = np.abs(load_recording(tmp_path / "quiet.npz").depth.astype(float) - 3000) < 400
    assert 0.08 < 1 - (recordings["noisy"].depth[subject] > 0).mean() < 0.13
    # The second person stands 4 m away to the camera's left, above the floor: depth returns
    # there that the scene without it lacks.
    def left_upper_at_4m(name: str) -> int:
        z = recordings[name].depth[0][10:36, :30].astype(float) / 1000
        return np.count_nonzero((z > 3.8) & (z < 4.2))

    assert left_upper_at_4m("bystander") > 40 and left_upper_at_4m("box_behind") < 5
    # Close up, the body runs off the top and the bottom of the image; far away it is small.
    close = recordings["close"].depth[0] / 1000
    near_body = (close > 0.8) & (close < 1.6)
    assert near_body[0].any() and near_body[-1].any()
    assert body["far"].mean() < 0.5 * body["bystander"].mean()
    # Seated: the pelvis starts well below where it ends up.
    pelvis_y = recordings["seated"].gt_joints[:, PELVIS, 1]  # camera y points down
    assert pelvis_y[0] - pelvis_y[-1] > 0.25
    # Side-on shows a narrower body than facing the camera.
    assert body["side_on"][0] < 0.7 * body["bystander"][0]


# --- the tracker through them ------------------------------------------------------------


def test_every_scene_gives_a_row_per_frame_and_none_while_nobody_is_there(
    recordings: dict[str, Recording], tracked: dict[str, TrackResult]
) -> None:
    for name, rec in recordings.items():
        result = tracked[name]
        assert len(result) == len(rec), name
        away = np.array(rec.meta["body_pixels"]) == 0
        has_row = np.isfinite(result.joints).all(axis=(1, 2))
        assert not (has_row & away).any(), name
        assert set(result.extras["status"]) <= {"tracking", "started", "lost", "no_subject"}, name


def test_nan_rows_exactly_while_out_of_view_and_a_fresh_start_on_return(
    recordings: dict[str, Recording], tracked: dict[str, TrackResult]
) -> None:
    rec, result = recordings["walk_out"], tracked["walk_out"]
    away = np.array(rec.meta["body_pixels"]) == 0
    has_row = np.isfinite(result.joints).all(axis=(1, 2))
    assert np.array_equal(~has_row, away)
    status = list(result.extras["status"])
    assert status[3:7] == ["no_subject"] * 4 and status[7] == "started"
    scores = frame_scores(result, rec)
    assert np.nanmean(scores[:3]) > 0.7 and np.nanmean(scores[8:]) > 0.7
    m = scene_metrics(result, rec)
    assert m["out_of_view"] == 4 and m["rows_while_out_of_view"] == 0 and m["returns"] == [7]


def test_a_lost_subject_is_found_again(
    recordings: dict[str, Recording], tracked: dict[str, TrackResult]
) -> None:
    rec, result = recordings["frame_gap"], tracked["frame_gap"]
    status = list(result.extras["status"])
    jump, lost_frames = 3, TrackerParams().init.lost_frames  # 0.7 m to the side from frame 3 on
    assert "lost" in status[jump : jump + 2]  # the prediction cannot follow such a jump ...
    for i in range(len(status) - lost_frames):  # ... and a run of lost frames ends in a fresh start
        if status[i : i + lost_frames] == ["lost"] * lost_frames:
            assert status[i + lost_frames] == "started", status
    m = scene_metrics(result, rec)
    assert m["losses"] and None not in m["recover_after_loss"]
    assert max(m["recover_after_loss"]) <= lost_frames + 2
    assert np.nanmean(frame_scores(result, rec)[-2:]) > 0.7


# --- the benchmark's numbers ---------------------------------------------------------------


def synthetic_pair(tmp_path: Path, body: list[int], status: list[str], good: list[bool]) -> tuple:
    """A recording whose subject has `body` visible pixels per frame, and a result with the given
    statuses whose joints are right (`good`) or 0.5 m off; frames with 0 pixels get NaN."""
    n = len(body)
    gt = np.tile(np.linspace(0.0, 1.0, 48, dtype=np.float32).reshape(1, 16, 3) + np.float32(3.0), (n, 1, 1))
    gt[np.array(body) == 0] = np.nan
    save_recording(tmp_path / "rec.npz", np.zeros((n, 4, 4), np.uint16), [10.0, 10.0, 2.0, 2.0],
                   np.arange(n) / 25.0, {"sensor": "t", "fps": 25.0, "source": "t", "body_pixels": body},
                   gt_joints=gt, gt_joint_names=JOINT_NAMES)  # fmt: skip
    joints = np.where(np.array(good)[:, None, None], gt, gt + np.float32(0.5))
    joints[np.array(status) == "no_subject"] = np.nan
    result = TrackResult(joints=joints, frame_seconds=np.full(n, 0.5), state=np.zeros((n, 45)),
                         log_likelihood=np.zeros(n), params="{}",
                         extras={"status": np.array(status)})  # fmt: skip
    return result, load_recording(tmp_path / "rec.npz")


def test_scene_metrics_count_losses_and_recoveries(tmp_path: Path) -> None:
    body = [900, 900, 400, 0, 0, 300, 900, 900, 900, 900, 900, 900]
    status = ["started", "tracking", "tracking", "no_subject", "no_subject", "started", "tracking",
              "tracking", "lost", "lost", "started", "tracking"]  # fmt: skip
    good = [True, True, True, False, False, False, False, True, False, False, False, True]
    result, rec = synthetic_pair(tmp_path, body, status, good)
    m = scene_metrics(result, rec)
    assert m["out_of_view"] == 2 and m["rows_while_out_of_view"] == 0
    assert m["lost"] == 2  # frames 8 and 9: lost while in view; 3 and 4 were out of view
    assert m["returns"] == [6]  # frame 5 shows a third of the body: back in view at 6
    assert m["recover_after_return"] == [1]  # good again at frame 7
    assert m["losses"] == [8] and m["recover_after_loss"] == [3]  # good again at frame 11
    assert m["p_at_10cm"] == pytest.approx(5 / 10)  # 5 good frames of the 10 with ground truth
    assert m["fps"] == pytest.approx(2.0)
    assert m["frame_scores"][:3] == [1.0, 1.0, 1.0] and m["frame_scores"][3] is None


def test_the_bench_command_writes_its_table(tmp_path: Path) -> None:
    params = tmp_path / "fast.json"
    params.write_text(json.dumps(FAST))
    out = tmp_path / "bench"
    args = ["--quick", "--frames", "3", "--scene", "far", "--params", str(params), "--out-dir", str(out)]
    assert main(args) == 0
    report = json.loads((out / "scenes.json").read_text())
    assert [r["scene"] for r in report["rows"]] == ["far"] and report["rows"][0]["frames"] == 3
    table = (out / "scenes.md").read_text().splitlines()
    assert table[0].startswith("| scene | frames | P@10cm") and table[2].startswith("| far | 3 |")
    assert (out / "scenes.png").stat().st_size > 100


def test_the_bench_command_refuses_an_unknown_scene(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["--quick", "--scene", "moon", "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scene 'moon'" in err[0] and "walk_out" in err[0]


# --- full size, default parameters -------------------------------------------------------


@pytest.mark.slow
def test_full_size_scenes_with_the_default_parameters(tmp_path: Path, motion_dir: Path) -> None:
    """The benchmark itself (`python -m tracker.bench.scenes`, 50 frames a scene, about an hour)."""
    rows = {r["scene"]: r for r in run_scene_bench(tmp_path, TrackerParams(), 50, motion_dir)["rows"]}
    assert len(rows) == len(hard_scenes(50))
    assert all(r["rows_while_out_of_view"] == 0 for r in rows.values())
    walk_out = rows["walk_out"]
    assert walk_out["out_of_view"] > 0 and walk_out["returns"]
    assert None not in walk_out["recover_after_return"]
    assert rows["frame_gap"]["recover_after_loss"] and rows["frame_gap"]["recover_after_loss"][-1] is not None
    assert rows["bystander"]["p_at_10cm"] > 0.8
