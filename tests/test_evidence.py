"""Evidence propagation (unscented update) and data association of detections."""

from dataclasses import replace

import numpy as np
import pytest
from helpers import INTR

from tracker.evidence.association import associate, matched_support, support
from tracker.evidence.propagate import (
    anchor_positions,
    anchors,
    chain_dofs,
    propagate,
    span_distance,
)
from tracker.io.recording import JOINT_NAMES
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.depth import DepthLikelihood
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.skeleton import BODY_CHAIN, DOFS, TRUNK_PARTS, dof_index
from tracker.observe.detect import Detection
from tracker.params import EvidenceParams, LikelihoodParams, SearchParams
from tracker.search.climb import hill_climb, search_steps

TORSO = [JOINT_NAMES.index(n) for n in ("pelvis", "chest", "neck", "left_hip", "right_hip")]


def test_the_unscented_update_moves_a_hand_20cm_and_keeps_the_torso(model: BodyModel) -> None:
    state = model.standing_state(position=(0.0, 0.1, 3.0), yaw=0.2)
    for anchor in anchors(model)["hand"]:
        seen = anchor_positions(model, state[None], anchor)[0]
        for move in ((0.0, -0.2, 0.0), (0.0, 0.0, -0.2), (0.12, -0.12, -0.1)):
            target = seen + np.array(move)
            out = propagate(model, state, anchor, target, EvidenceParams())
            assert np.linalg.norm(out.predicted - target) < 0.02, (anchor.name, move)
            torso = model.joints(out.state[None])[0][TORSO] - model.joints(state[None])[0][TORSO]
            assert np.linalg.norm(torso, axis=1).max() < 0.01, (anchor.name, move)
            # Only the chain from the root to the hand moved, and within the joint limits.
            moved = np.flatnonzero(np.abs(out.state - state) > 1e-9)
            assert set(moved) <= set(chain_dofs(anchor.part))
            assert all(DOFS[d].lower <= out.state[d] <= DOFS[d].upper for d in moved)


def test_a_joint_at_its_limit_leaves_the_move_to_the_others(model: BodyModel) -> None:
    state = model.standing_state(position=(0.0, 0.1, 3.0))
    elbow = dof_index("l_elbow.flex")
    state[elbow] = DOFS[elbow].lower  # straight arm: reaching nearer needs the shoulder too
    anchor = anchors(model)["hand"][0]
    target = anchor_positions(model, state[None], anchor)[0] + np.array([0.0, -0.15, -0.15])
    out = propagate(model, state, anchor, target, EvidenceParams())
    assert np.linalg.norm(out.predicted - target) < 0.02
    assert out.state[elbow] >= DOFS[elbow].lower


class _Scene:
    """A rendered frame of a known pose and a tracker's climb over one limb."""

    def __init__(self, model: BodyModel, truth: np.ndarray) -> None:
        renderer = make_renderer(INTR, ErrorModel(), "gl", batch=16)
        renderer.set_mesh(model.display_mesh)
        observed = renderer.render_depth(model.skin_matrices(truth[None]))[0]
        renderer.close()
        self.model = model
        self.lik = DepthLikelihood(INTR, LikelihoodParams(), "gl", batch=64)
        self.lik.set_mesh(model.tracking_mesh)
        self.lik.set_frame(observed)

    def objective(self, states: np.ndarray) -> np.ndarray:
        return self.lik.log_likelihood(self.model.skin_matrices(states))

    def climb(self, start: np.ndarray, anchor, backing, seen):
        s = SearchParams()
        limb = [d for d in chain_dofs(anchor.part) if DOFS[d].part not in TRUNK_PARTS]
        return hill_climb(
            lambda states: self.objective(states) + backing(states), start, BODY_CHAIN,
            replace(s, max_passes=2, max_hypotheses=2000, limb_poses=False),
            steps=search_steps(BODY_CHAIN, limb),
        )


def _detection(label: str, position: np.ndarray, score: float = 0.9) -> Detection:
    return Detection(label, tuple(float(v) for v in position), score, (0, 0), (0.0, -1.0), 1.0)


@pytest.fixture(scope="module")
def raised_arm(model: BodyModel):
    """Truth: left arm raised to the side; estimate: the same pose with the arm still down."""
    truth = model.standing_state(position=(0.0, 0.1, 3.0))
    truth[dof_index("l_shoulder.rz")] = 1.3
    truth[dof_index("l_elbow.flex")] = 0.6
    estimate = model.standing_state(position=(0.0, 0.1, 3.0))
    scene = _Scene(model, truth)
    yield scene, truth, estimate
    scene.lik.close()


def test_a_true_hand_detection_is_accepted_and_brings_the_arm_back(model: BodyModel, raised_arm) -> None:
    scene, truth, estimate = raised_arm
    left, right = anchors(model)["hand"]
    hand = anchor_positions(model, truth[None], left)[0]
    other = anchor_positions(model, estimate[None], right)[0]  # the right hand, already explained
    dets = [_detection("hand", hand), _detection("hand", other, 0.8)]
    start = float(scene.objective(estimate[None])[0])
    out = associate(model, dets, estimate, start, scene.climb, EvidenceParams())
    assert [o.status for o in out.outcomes] == ["accepted", "pruned"]
    assert out.outcomes[0].part == "l_hand" and out.outcomes[1].part == "r_hand"
    assert out.score > start
    wrist = JOINT_NAMES.index("left_wrist")
    err = np.linalg.norm(model.joints(out.state[None])[0][wrist] - model.joints(truth[None])[0][wrist])
    before = np.linalg.norm(model.joints(estimate[None])[0][wrist] - model.joints(truth[None])[0][wrist])
    assert before > 0.3 and err < 0.06, (before, err)
    assert out.hypotheses == sum(p.hypotheses for o in out.outcomes for p in o.proposals) > 0


@pytest.mark.parametrize("where", ["floor", "torso"])
def test_a_false_detection_is_rejected(model: BodyModel, raised_arm, where: str) -> None:
    scene, truth, _ = raised_arm
    joints = model.joints(truth[None])[0]
    if where == "floor":
        ankle = joints[JOINT_NAMES.index("left_ankle")]
        position = ankle + np.array([0.45, 0.07, -0.3])  # on the floor beside the feet
    else:
        position = joints[JOINT_NAMES.index("chest")] + np.array([0.05, 0.05, -0.12])
    start = float(scene.objective(truth[None])[0])
    out = associate(model, [_detection("hand", position)], truth, start, scene.climb, EvidenceParams())
    (outcome,) = out.outcomes
    assert outcome.status == "rejected"
    assert len(outcome.proposals) == 2  # tried as either hand, neither kept
    assert np.array_equal(out.state, truth) and out.score == start


def _failing_climb(calls: list[str]):
    """A climb that records which part it was asked to move and scores far below any start."""

    def climb(start, anchor, backing, seen):
        from tracker.search.climb import SearchResult

        calls.append(anchor.name)
        return SearchResult(start, -1e9, [-1e9], 1)

    return climb


def test_switches_prune_and_threshold(model: BodyModel) -> None:
    state = model.standing_state(position=(0.0, 0.1, 3.0))
    head = anchor_positions(model, state[None], anchors(model)["head"][0])[0]
    calls: list[str] = []
    climb = _failing_climb(calls)

    weak = _detection("head", head, score=0.2)
    strong = _detection("head", head + 0.01)
    out = associate(model, [strong, weak], state, 0.0, climb, EvidenceParams())
    assert [o.status for o in out.outcomes] == ["pruned", "ignored"] and calls == []
    out = associate(model, [strong], state, 0.0, climb, EvidenceParams(prune=False))
    assert [o.status for o in out.outcomes] == ["rejected"] and calls == ["head"]
    out = associate(model, [strong], state, 0.0, climb, EvidenceParams(prune=False, max_candidates=0))
    assert [o.status for o in out.outcomes] == ["ignored"]


def test_a_hand_seen_at_the_wrist_is_tried_as_that_hand_only(model: BodyModel) -> None:
    """The extremum of a curled or foreshortened hand lies near the wrist, 12 cm from the hand's
    anchor: too far to count as explained, it is tried as the hand whose span (wrist to
    fingertip) it lies on, not also as the other hand."""
    state = model.standing_state(position=(0.0, 0.1, 3.0))
    left = anchors(model)["hand"][0]
    wrist = model.joints(state[None])[0][JOINT_NAMES.index("left_wrist")]
    seen = wrist - 0.03 * wrist / np.linalg.norm(wrist)  # the wrist's surface, towards the camera
    assert np.linalg.norm(anchor_positions(model, state[None], left)[0] - seen) > 0.1
    assert span_distance(model, state, left, seen) < 0.02
    calls: list[str] = []
    climb = _failing_climb(calls)

    out = associate(model, [_detection("hand", seen)], state, 0.0, climb, EvidenceParams())
    assert [(o.status, o.part) for o in out.outcomes] == [("rejected", "l_hand")] and calls == ["l_hand"]
    far = seen + np.array([0.0, 0.0, -0.25])  # off both hands' spans: tried as either
    calls.clear()
    associate(model, [_detection("hand", far)], state, 0.0, climb, EvidenceParams())
    assert sorted(calls) == ["l_hand", "r_hand"]


def test_detections_at_the_image_border_are_ignored(model: BodyModel, raised_arm) -> None:
    """An arm cut by the edge of the view ends there as well: such a 'hand' is not tried, while
    the same detection away from the border is (and accepted, as above)."""
    scene, truth, estimate = raised_arm
    left = anchors(model)["hand"][0]
    hand = anchor_positions(model, truth[None], left)[0]
    start = float(scene.objective(estimate[None])[0])
    size = (INTR.width, INTR.height)
    for pixel, status in (((40, 0), "ignored"), ((0, 70), "ignored"), ((INTR.width - 2, 70), "ignored"),
                          ((40, 1), "ignored"), ((40, 2), "accepted")):
        det = Detection("hand", tuple(float(v) for v in hand), 0.9, pixel, (0.0, -1.0), 1.0)
        out = associate(model, [det], estimate, start, scene.climb, EvidenceParams(), size)
        assert out.outcomes[0].status == status, pixel
    det = Detection("hand", tuple(float(v) for v in hand), 0.9, (40, 0), (0.0, -1.0), 1.0)
    out = associate(model, [det], estimate, start, scene.climb, EvidenceParams(border_px=0), size)
    assert out.outcomes[0].status == "accepted"  # the rule switched off


def test_support_counts_each_explained_detection_once(model: BodyModel) -> None:
    state = model.standing_state(position=(0.0, 0.1, 3.0))
    left, right = anchors(model)["hand"]
    hand = anchor_positions(model, state[None], left)[0]
    params = EvidenceParams(support_nats=40.0)
    on = support(model, [_detection("hand", hand, 0.9)], params)(state[None])[0]
    assert on == pytest.approx(36.0, abs=1e-6)
    twice = [_detection("hand", hand, 0.9), _detection("hand", hand + 0.01, 0.8)]
    assert support(model, twice, params)(state[None])[0] == pytest.approx(on, abs=1e-6)
    at_radius = support(model, [_detection("hand", hand + [0.1, 0.0, 0.0], 0.9)], params)(state[None])[0]
    assert at_radius == pytest.approx(36.0 * np.exp(-0.5), rel=0.01)
    far = support(model, [_detection("hand", hand + [0.5, 0.0, 0.0], 0.9)], params)(state[None])[0]
    assert far < 0.2
    assert support(model, twice, EvidenceParams(support_nats=0.0))(state[None])[0] == 0.0


def test_one_detection_backs_one_anchor() -> None:
    """Support is a one-to-one matching: a lone hand detection between both hands backs one of
    them, and two detections go to the pairing that explains most."""
    one_between = np.array([[[1.0], [0.8]]])  # N=1, two anchors, one detection
    assert matched_support(one_between)[0] == pytest.approx(1.0)
    crossed = np.array([[[1.0, 0.5], [0.9, 0.0]], [[0.2, 0.0], [0.0, 0.3]]])
    np.testing.assert_allclose(matched_support(crossed), [1.4, 0.5])
    assert matched_support(np.zeros((3, 1, 2))).tolist() == [0.0, 0.0, 0.0]


def test_support_decides_where_the_depth_cannot(model: BodyModel) -> None:
    """With a depth objective that cannot tell the arm's poses apart, a true detection is kept
    only because of its support, and its score stays the depth objective alone."""
    from tracker.search.climb import SearchResult

    estimate = model.standing_state(position=(0.0, 0.1, 3.0))
    truth = estimate.copy()
    truth[dof_index("l_shoulder.rz")] = 1.3
    hand = anchor_positions(model, truth[None], anchors(model)["hand"][0])[0]

    def flat_climb(start, anchor, backing, seen):
        return SearchResult(start, -100.0 + float(backing(start[None])[0]), [-100.0], 1)

    det = [_detection("hand", hand)]
    out = associate(model, det, estimate, -100.0, flat_climb, EvidenceParams())
    assert out.outcomes[0].status == "accepted" and out.outcomes[0].part == "l_hand"
    assert out.score == pytest.approx(-100.0)
    moved = np.linalg.norm(anchor_positions(model, out.state[None], anchors(model)["hand"][0])[0] - hand)
    assert moved < 0.03
    out = associate(model, det, estimate, -100.0, flat_climb, EvidenceParams(support_nats=0.0))
    assert out.outcomes[0].status == "rejected" and np.array_equal(out.state, estimate)


def test_the_best_correspondence_of_a_detection_wins_not_the_nearest(model: BodyModel) -> None:
    """A hand detection nearer the left hand, where moving the right hand explains more: both
    are tried from the same state and the right hand is kept."""
    from tracker.search.climb import SearchResult

    estimate = model.standing_state(position=(0.0, 0.1, 3.0))
    left = anchors(model)["hand"][0]
    hand = anchor_positions(model, estimate[None], left)[0] + np.array([0.0, -0.3, 0.0])
    gains = {"l_hand": 10.0, "r_hand": 25.0}
    starts = []

    def climb(start, anchor, backing, seen):
        starts.append(anchor.name)
        return SearchResult(start, -100.0 + gains[anchor.name] + float(backing(start[None])[0]), [], 1)

    out = associate(model, [_detection("hand", hand)], estimate, -100.0, climb, EvidenceParams())
    (outcome,) = out.outcomes
    assert starts == ["l_hand", "r_hand"]  # nearest first, both tried
    assert outcome.status == "accepted" and outcome.part == "r_hand"
    assert [p.accepted for p in outcome.proposals] == [False, True]
    assert out.score == pytest.approx(-75.0)
