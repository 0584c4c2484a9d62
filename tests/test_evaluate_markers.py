"""Scoring results against skin markers: offsets fitted on parts, errors of later frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import flat_recording

from tracker.__main__ import main
from tracker.evaluate.joints import EvaluationError
from tracker.evaluate.markers import evaluate_markers
from tracker.io.results import TrackResult, save_result
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.model.skeleton import PARTS, bone_ends, dof_index

T, FIT = 40, 10
SHAPE = BodyShape.for_height(1.82).with_limbs(arm_factor=1.04)
MARKER_PARTS = ("l_forearm", "r_shin", "head", "chest", "pelvis", "l_hand", "r_upper_arm")


def moving_states(body: BodyModel) -> np.ndarray:
    """A body that turns, bends and swings its limbs over T frames."""
    states = np.tile(body.standing_state((0.1, 0.2, 3.0)), (T, 1))
    phase = np.linspace(0, 2 * np.pi, T)
    states[:, dof_index("root.yaw")] += 0.4 * np.sin(phase)
    states[:, dof_index("root.x")] += 0.3 * np.sin(phase / 2)
    states[:, dof_index("l_shoulder.rx")] = -0.8 * np.sin(phase)
    states[:, dof_index("l_elbow.flex")] = 0.2 + 1.0 * (1 - np.cos(phase))
    states[:, dof_index("r_knee.flex")] = 0.6 * (1 - np.cos(phase))
    states[:, dof_index("neck.ry")] = 0.5 * np.sin(2 * phase)
    states[:, dof_index("lumbar.rx")] = 0.3 * np.sin(phase)
    return states


def skin_markers(body: BodyModel, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Markers 4 cm off the middle of each part's bone: (T, M, 3) positions and their local offsets."""
    ends = bone_ends(body.skeleton)
    local = []
    for name in MARKER_PARTS:
        along = ends[PARTS[name]]
        side = np.cross(along, [0.3, 0.2, 1.0])
        local.append(0.45 * along + 0.04 * side / np.linalg.norm(side))
    parts = np.array([PARTS[n] for n in MARKER_PARTS])
    world = body.world_transforms(states)[:, parts]
    markers = np.einsum("tmij,mj->tmi", world[..., :3, :3], np.array(local)) + world[..., :3, 3]
    return markers, np.array(local)


def result_of(body: BodyModel, states: np.ndarray) -> TrackResult:
    joints = np.where(np.isfinite(states).all(axis=1)[:, None, None],
                      body.joints(np.nan_to_num(states)), np.nan)
    return TrackResult(joints=joints, frame_seconds=np.full(T, 0.1), state=states,
                       log_likelihood=np.zeros(T), params="{}",
                       extras={"body_shape": np.array(SHAPE.to_json())})


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return BodyModel(SHAPE)


def test_true_poses_score_zero_error_and_find_each_markers_part(body: BodyModel) -> None:
    states = moving_states(body)
    markers, _ = skin_markers(body, states)
    markers[25, 2] = np.nan  # the head marker unseen in one frame
    ids = np.arange(10, 10 + len(MARKER_PARTS))
    m = evaluate_markers(result_of(body, states), markers, ids, fit_frames=FIT)
    assert [m["per_marker"][str(i)]["part"] for i in ids] == list(MARKER_PARTS)
    assert m["mean_error_mm"] < 1e-3 and m["p_at_10cm"] == 1.0
    assert m["frames"] == T - FIT and m["missing"] == 0
    assert m["per_marker"]["12"]["frames"] == T - FIT - 1


def test_errors_after_the_fit_window_are_measured(body: BodyModel) -> None:
    states = moving_states(body)
    markers, _ = skin_markers(body, states)
    ids = np.arange(len(MARKER_PARTS))

    shifted = states.copy()
    shifted[FIT:, 0] += 0.05  # 5 cm off after the fit window: every marker 50 mm off
    m = evaluate_markers(result_of(body, shifted), markers, ids, fit_frames=FIT)
    assert m["mean_error_mm"] == pytest.approx(50.0, abs=1e-3) and m["p_at_10cm"] == 1.0

    shifted[FIT:, 0] += 0.10  # 15 cm: none within 10 cm
    assert evaluate_markers(result_of(body, shifted), markers, ids, fit_frames=FIT)["p_at_10cm"] == 0.0

    bent = states.copy()
    bent[FIT:, dof_index("l_elbow.flex")] += 0.5  # only the forearm and hand markers move
    per = evaluate_markers(result_of(body, bent), markers, ids, fit_frames=FIT)["per_marker"]
    wrong = {MARKER_PARTS[int(k)] for k, s in per.items() if s["mean_error_mm"] > 1}
    assert wrong == {"l_forearm", "l_hand"}

    lost = states.copy()
    lost[30] = np.nan
    m = evaluate_markers(result_of(body, lost), markers, ids, fit_frames=FIT)
    assert m["missing"] == len(MARKER_PARTS)
    assert m["p_at_10cm"] == pytest.approx(1 - 1 / (T - FIT)) and m["mean_error_mm"] < 1e-3


def test_evaluate_markers_command(
    body: BodyModel, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    states = moving_states(body)
    markers, _ = skin_markers(body, states)
    rec, res = tmp_path / "rec.npz", tmp_path / "res.npz"
    flat_recording(rec, T, 25, sensor="SR4000",
                   extras={"gt_markers": markers.astype(np.float32),
                           "gt_marker_ids": np.arange(len(MARKER_PARTS), dtype=np.int32)})
    save_result(res, result_of(body, states))
    assert main(["evaluate", str(res), str(rec), "--markers", "--fit-frames", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fit_frames"] == 5 and out["p_at_10cm"] == 1.0 and out["frames"] == T - 5
    assert main(["evaluate", str(res), str(rec), "--markers"]) == 0
    assert "overall: mean error 0.0 mm, P@10cm 100.0%" in capsys.readouterr().out

    assert main(["evaluate", str(res), str(rec), "--markers", "--fit-frames", str(T)]) == 2
    assert "--fit-frames must be between 1 and 39" in capsys.readouterr().err
    plain = tmp_path / "plain.npz"
    flat_recording(plain, T, 25, sensor="SR4000")
    assert main(["evaluate", str(res), str(plain), "--markers"]) == 2
    assert "has no marker ground truth" in capsys.readouterr().err
    assert main(["evaluate", str(res), str(plain)]) == 2  # without --markers: joint ground truth, as before
    assert "has no ground truth" in capsys.readouterr().err


def test_result_without_a_body_shape_is_refused(body: BodyModel) -> None:
    states = moving_states(body)
    markers, _ = skin_markers(body, states)
    r = result_of(body, states)
    bare = TrackResult(r.joints, r.frame_seconds, r.state, r.log_likelihood, r.params)
    with pytest.raises(ValueError, match="no 'body_shape'"):
        evaluate_markers(bare, markers, np.arange(len(MARKER_PARTS)), FIT)
    with pytest.raises(EvaluationError, match="the markers 3"):
        evaluate_markers(r, markers[:3], np.arange(len(MARKER_PARTS)), 1)
