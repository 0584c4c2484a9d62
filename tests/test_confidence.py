"""Per-joint confidence: high where the sensor sees a part that fits, low where it is hidden."""

import numpy as np
import pytest
from helpers import INTR

from tracker.evidence.association import DetectionOutcome
from tracker.evidence.confidence import DETECTION_CONFIDENCE, joint_confidence, joint_evidence
from tracker.io.recording import JOINT_NAMES
from tracker.likelihood.depth import DepthLikelihood
from tracker.model.body import BodyModel
from tracker.model.skeleton import dof_index
from tracker.model.skin import skin_vertices
from tracker.observe.detect import Detection
from tracker.params import LikelihoodParams

TRUNK = [JOINT_NAMES.index(n) for n in ("chest", "pelvis", "head", "neck")]


@pytest.fixture(scope="module")
def scene():
    model = BodyModel()
    lik = DepthLikelihood(INTR, LikelihoodParams(), "gl", batch=4)
    lik.set_mesh(model.tracking_mesh)
    yield model, lik
    lik.close()


def _posed(scene, truth: np.ndarray, estimate: np.ndarray) -> tuple:
    """What the tracker hands confidence for `estimate` on a frame that shows `truth` (rendered,
    noise-free): mesh, posed vertices, rendered depth, residual."""
    model, lik = scene
    lik.set_frame(lik.renderer.render_depth(model.skin_matrices(truth[None]))[0])
    skin = model.skin_matrices(estimate[None])[0]
    rendered, residual = lik.residual(skin)
    return model.tracking_mesh, skin_vertices(model.tracking_mesh, skin), rendered, residual


def _confidence(scene, truth: np.ndarray, estimate: np.ndarray, outcomes=(), lost=False) -> dict[str, float]:
    conf = joint_confidence(*_posed(scene, truth, estimate), INTR, list(outcomes), lost)
    assert conf.shape == (16,) and ((conf >= 0) & (conf <= 1)).all()
    return dict(zip(JOINT_NAMES, conf, strict=True))


def _evidence(scene, truth: np.ndarray, estimate: np.ndarray) -> dict[str, dict[str, float]]:
    ev = joint_evidence(*_posed(scene, truth, estimate), INTR)
    keys = ("seen", "offset", "missing")
    return {key: dict(zip(JOINT_NAMES, getattr(ev, key), strict=True)) for key in keys}


def _side_on(model: BodyModel) -> np.ndarray:
    """Turned 90 degrees, right side to the camera: the left arm and leg are behind the body."""
    return model.standing_state(position=(0.0, 0.1, 3.0), yaw=np.pi / 2)


def test_an_arm_hidden_behind_the_torso_gets_low_confidence(scene) -> None:
    model, _ = scene
    state = _side_on(model)
    conf = _confidence(scene, state, state)
    for j in ("left_elbow", "left_wrist", "left_knee", "left_ankle"):
        assert conf[j] < 0.2, (j, conf[j])
    for j in ("right_elbow", "right_wrist", "right_knee", "right_ankle", "chest", "pelvis", "head"):
        assert conf[j] >= 0.8, (j, conf[j])


def test_facing_the_camera_every_joint_is_confident(scene) -> None:
    model, _ = scene
    state = model.standing_state(position=(0.0, 0.1, 3.0))
    state[dof_index("l_shoulder.rz")] = 1.2  # left arm out to the side
    conf = _confidence(scene, state, state)
    assert min(conf.values()) >= 0.8, conf


def test_an_arm_where_the_sensor_sees_nothing_gets_low_confidence(scene) -> None:
    model, _ = scene
    truth = model.standing_state(position=(0.0, 0.1, 3.0))
    estimate = truth.copy()
    estimate[dof_index("l_shoulder.rz")] = 1.3  # raised in the estimate, down in the data
    estimate[dof_index("l_elbow.flex")] = 0.8
    conf = _confidence(scene, truth, estimate)
    assert conf["left_wrist"] < 0.3 and conf["left_elbow"] < 0.5, conf
    assert min(conf[JOINT_NAMES[j]] for j in TRUNK) >= 0.8, conf
    assert conf["right_wrist"] >= 0.8, conf


def test_an_arm_swung_back_in_depth_shows_an_offset_and_leaves_pixels_over(scene) -> None:
    model, _ = scene
    truth = model.standing_state(position=(0.0, 0.1, 3.0))
    truth[dof_index("l_shoulder.rz")] = 1.2  # out to the side
    estimate = truth.copy()
    estimate[dof_index("l_shoulder.ry")] += 0.5  # the same arm, swung back: the wrist 25 cm deeper
    ev = _evidence(scene, truth, estimate)
    assert ev["offset"]["left_elbow"] >= 0.05 and abs(ev["offset"]["right_elbow"]) < 0.01, ev["offset"]
    assert ev["missing"]["left_wrist"] > 0.3 and ev["missing"]["right_wrist"] == 0.0, ev["missing"]
    conf = _confidence(scene, truth, estimate)
    assert conf["left_elbow"] < 0.2 and conf["left_wrist"] < 0.2 and conf["right_wrist"] >= 0.8, conf


def test_an_arm_laid_over_the_torso_is_caught_by_the_pixels_left_over(scene) -> None:
    model, _ = scene
    truth = model.standing_state(position=(0.0, 0.1, 3.0))
    truth[dof_index("r_shoulder.rx")] = -2.6  # raised forward and up
    estimate = model.standing_state(position=(0.0, 0.1, 3.0))
    estimate[dof_index("r_shoulder.rx")] = -0.6  # folded in front of the body
    estimate[dof_index("r_elbow.flex")] = 1.6
    ev = _evidence(scene, truth, estimate)
    assert ev["missing"]["right_wrist"] > 1.0 and ev["missing"]["left_wrist"] == 0.0, ev["missing"]
    conf = _confidence(scene, truth, estimate)
    assert conf["right_elbow"] < 0.2 and conf["right_wrist"] < 0.2, conf
    assert min(conf[j] for j in ("left_shoulder", "left_elbow", "left_wrist", "chest", "head")) >= 0.8, conf


def test_a_confirmed_detection_vouches_for_a_hidden_hand_and_lost_halves(scene) -> None:
    model, _ = scene
    state = _side_on(model)
    det = Detection("hand", (0.0, 0.0, 3.0), 0.9, (0, 0), (0.0, 1.0), 0.8)
    seen = _confidence(scene, state, state, [DetectionOutcome(det, "accepted", "l_hand", 0.02)])
    assert seen["left_wrist"] >= DETECTION_CONFIDENCE and seen["left_elbow"] < 0.2
    rejected = _confidence(scene, state, state, [DetectionOutcome(det, "rejected", "l_hand", 0.4)])
    assert rejected["left_wrist"] < 0.2
    plain = _confidence(scene, state, state)
    lost = _confidence(scene, state, state, lost=True)
    assert lost["chest"] == pytest.approx(0.5 * plain["chest"])


def test_the_debugger_colours_joints_green_when_confident_and_red_when_not() -> None:
    from app.colours import confidence_colours

    rgb = confidence_colours(np.array([1.0, 0.5, 0.0])).astype(int)
    assert rgb[0][1] > 150 and rgb[0][0] < 100  # green
    assert rgb[1][0] > 200 and rgb[1][1] > 200  # yellow
    assert rgb[2][0] > 200 and rgb[2][1] < 100  # red
