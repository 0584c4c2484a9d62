"""Head/hand/foot detection: AGEX on rendered poses, the shipped classifier on held-out frames."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from helpers import INTR, RECORDINGS

from tracker.bench.synth import Scene, plane_depths
from tracker.io.recording import JOINT_NAMES, Frame, Intrinsics, load_recording
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.skeleton import PARTS, dof_index
from tracker.observe import detect
from tracker.observe.preprocess import preprocess

KINECT = Intrinsics.from_fov(640, 480, 62.0, 48.6)
TIPS = ("crown", "l_fingertip", "r_fingertip", "l_toe", "r_toe")
TIP_PARTS = ("head", "l_hand", "r_hand", "l_foot", "r_foot")


def star_pose(model: BodyModel, position=(0.0, 0.0, 3.4), yaw: float = 0.0) -> np.ndarray:
    """Arms out sideways, legs apart, facing the camera."""
    s = model.standing_state(position=position, yaw=yaw)
    s[dof_index("l_shoulder.rz")], s[dof_index("r_shoulder.rz")] = 0.7, -0.7
    s[dof_index("l_elbow.flex")] = s[dof_index("r_elbow.flex")] = 0.0
    s[dof_index("l_hip.rz")], s[dof_index("r_hip.rz")] = 0.3, -0.3
    return s


def tips(model: BodyModel, state: np.ndarray) -> np.ndarray:
    """(5, 3) crown, fingertips and toes of `state` in the camera frame."""
    ends = model.skeleton.ends
    parts = np.array([PARTS[p] for p in TIP_PARTS])
    return model.points_on_parts(state[None], parts, np.array([ends[n] for n in TIPS]))[0]


def render(model: BodyModel, state: np.ndarray, k: Intrinsics, scene: Scene | None = None) -> np.ndarray:
    """Depth (H, W) metres of the body alone, or in front of a scene's floor and wall."""
    with make_renderer(k, ErrorModel(), "gl", batch=1) as renderer:
        renderer.set_mesh(model.tracking_mesh)
        body = renderer.render_depth(model.skin_matrices(state[None]))[0]
    if scene is None:
        return body.astype(np.float32)
    room = plane_depths(scene, k)
    return np.where((body > 0) & ((body < room) | (room == 0)), body, room).astype(np.float32)


@pytest.mark.parametrize("k", [INTR, KINECT], ids=["176x144", "640x480"])
def test_agex_first_five_extrema_are_head_hands_and_feet(model: BodyModel, k: Intrinsics) -> None:
    state = star_pose(model)
    result = detect.agex(render(model, state, k), k)
    assert len(result.extrema) == detect.AgexParams().n_points
    first = np.array([e.position for e in result.extrema[:5]])
    distance = np.linalg.norm(first[:, None] - tips(model, state)[None], axis=-1)  # (5 found, 5 tips)
    nearest = distance.argmin(axis=1)
    assert sorted(nearest) == [0, 1, 2, 3, 4]  # each tip found once
    assert distance.min(axis=1).max() < 0.15  # measured: at most 0.08 m (crown, 176x144)
    # Orientation points out of the limb: the left fingertip's is along +u, the head's up.
    for e, tip in zip(result.extrema[:5], nearest, strict=True):
        expected = {0: (0, -1), 1: (1, 0), 2: (-1, 0), 3: (0.4, 0.9), 4: (-0.4, 0.9)}[int(tip)]
        assert np.dot(e.orientation, expected) > 0.6
    # The geodesic distances: feet farthest, then hands, head nearest of the five.
    geodesic = {TIPS[t]: e.geodesic_m for e, t in zip(result.extrema[:5], nearest, strict=True)}
    assert geodesic["crown"] < min(geodesic["l_fingertip"], geodesic["r_fingertip"])


def test_agex_on_an_empty_or_tiny_subject_finds_nothing() -> None:
    assert detect.agex(np.zeros((144, 176), np.float32), INTR).extrema == ()
    speck = np.zeros((144, 176), np.float32)
    speck[70:73, 80:83] = 3.0
    assert detect.agex(speck, INTR).extrema == ()


def test_agex_keeps_an_arm_in_front_of_the_torso_apart(model: BodyModel) -> None:
    """A hand 45 cm in front of the chest is reached along the arm, not across the depth jump."""
    state = model.standing_state(position=(0.0, 0.0, 3.0))
    for name, value in (("rx", -0.4), ("ry", -0.6), ("rz", -0.6)):
        state[dof_index(f"l_shoulder.{name}")] = value
    state[dof_index("l_elbow.flex")] = 1.2
    hand = model.points_on_parts(
        state[None], np.array([PARTS["l_hand"]]), model.skeleton.ends["l_fingertip"][None]
    )[0, 0]
    depth = render(model, state, INTR)
    u, v = np.rint(INTR.project(hand)).astype(int)
    assert depth[v, u] - hand[2] > 0.3  # the torso is far behind the fingertip's pixel

    def hand_extremum(params: detect.AgexParams) -> detect.Extremum:
        result = detect.agex(depth, INTR, params)
        return min(result.extrema, key=lambda e: np.linalg.norm(e.position - hand))

    gated = hand_extremum(detect.AgexParams())
    assert np.linalg.norm(gated.position - hand) < 0.1 and gated.rank == 0
    assert gated.geodesic_m > 0.95  # measured 1.04 m: shoulder, elbow, forearm
    # Without the depth gate the path cuts across to the chest: shorter, found later.
    ungated = hand_extremum(replace(detect.AgexParams(), edge_jump_m=1.0))
    assert ungated.geodesic_m < 0.8 and ungated.rank > 2  # measured 0.74 m, rank 4


@pytest.fixture(scope="module")
def detector() -> detect.Detector:
    return detect.load_detector()


def test_the_shipped_model_loads_once_without_pickle(detector: detect.Detector) -> None:
    assert detect.DEFAULT_MODEL.stat().st_size < 2e6
    assert detect.DEFAULT_MODEL.read_bytes()[:2] == b"\x1f\x8b"  # gzipped OpenCV file storage
    assert detect.load_detector() is detector
    meta = json.loads((detect.MODEL_DIR / "detector.json").read_text())
    assert meta["classes"] == list(detect.CLASSES)
    with pytest.raises(detect.DetectorError, match="detect_train"):
        detect.Detector.load(detect.MODEL_DIR / "missing.yml.gz")


def test_a_kinect_like_640x480_frame_gives_head_and_hands(model: BodyModel, detector) -> None:
    scene = Scene(camera_height_m=1.0, camera_tilt_deg=0.0, wall_distance_m=4.5)
    state = star_pose(model, position=(0.1, 0.05, 3.0), yaw=0.3)
    depth = render(model, state, KINECT, scene)
    rng = np.random.default_rng(0)
    depth = np.where(depth > 0, depth + rng.normal(0, 0.003, depth.shape), 0).astype(np.float32)
    frame = Frame(0, depth, KINECT, 0.0)
    found = detect.detect_frame(frame, preprocess(frame), detector)
    assert found == sorted(found, key=lambda d: -d.score)
    truth = tips(model, state)

    def near(label: str, target: np.ndarray) -> bool:
        return any(d.label == label and np.linalg.norm(np.array(d.position) - target) < 0.15 for d in found)

    assert near("head", truth[0])
    assert near("hand", truth[1]) and near("hand", truth[2])


def test_a_frame_without_anyone_gives_no_detections(detector) -> None:
    empty = Frame(0, np.zeros((144, 176), np.float32), INTR, 0.0)
    assert detect.detect_frame(empty, model=detector) == []


def test_detect_recording_writes_the_contract_form(detector) -> None:
    rec = load_recording(RECORDINGS / "walk.npz")
    frames = [rec.frame(i) for i in range(3)]
    out = detect.detect_recording(frames, detector)
    assert list(out) == ["frames"] and len(out["frames"]) == 3
    text = json.dumps(out)  # plain JSON types only
    for frame in json.loads(text)["frames"]:
        scores = [d["score"] for d in frame]
        assert scores == sorted(scores, reverse=True)
        for d in frame:
            assert set(d) == {"label", "position", "score"}
            assert d["label"] in detect.LABELS and len(d["position"]) == 3 and 0 <= d["score"] <= 1
        assert sum(d["label"] == "head" for d in frame) <= 1


def test_a_larger_camera_is_detected_as_tracking_sees_it(detector) -> None:
    rec = load_recording(RECORDINGS / "walk.npz")
    frames = [rec.frame(i) for i in range(2)]
    k = frames[0].intrinsics
    double = Intrinsics(2 * k.fx, 2 * k.fy, 2 * k.cx + 0.5, 2 * k.cy + 0.5, 2 * k.width, 2 * k.height)
    big = [Frame(f.index, np.repeat(np.repeat(f.depth, 2, axis=0), 2, axis=1), double, f.time)
           for f in frames]
    # Reduced to the working resolution, each pixel repeated twice over gives the native frame back.
    assert detect.detect_recording(big, detector, work_width=176) == detect.detect_recording(frames, detector)


def test_part_segments_and_labels_follow_the_joints() -> None:
    gt = np.full((len(JOINT_NAMES), 3), np.nan)
    j = {n: i for i, n in enumerate(JOINT_NAMES)}
    gt[j["head"]], gt[j["neck"]] = (0.0, -0.7, 3.0), (0.0, -0.55, 3.0)
    gt[j["left_elbow"]], gt[j["left_wrist"]] = (0.5, -0.4, 3.0), (0.75, -0.4, 3.0)
    parts = detect.part_segments(gt)
    assert len(parts["head"]) == 1 and len(parts["hand"]) == 1 and parts["foot"] == []
    np.testing.assert_allclose(parts["hand"][0][1], (0.9, -0.4, 3.0))
    points = np.array([(0.0, -0.85, 3.0), (0.93, -0.4, 3.0), (0.0, 0.0, 3.0)])
    assert list(detect.label_extrema(points, gt)) == [1, 2, 0]  # head, hand, none


# (precision, recall) floors on every third frame of recordings/{jumps,reach,walk}.npz, whose
# clips no training recording uses. Measured with the shipped model (132 frames):
#   head 0.985 / 0.970, hand 0.964 / 0.840, foot 0.992 / 0.942
# (all 390 frames: head 0.987 / 0.972, hand 0.971 / 0.855, foot 0.997 / 0.950).
# The floors are the targets (precision 0.9, recall 0.8), recall 0.9 for head and feet.
HELD_OUT_FLOOR = {
    "head": (0.9, 0.9),
    "hand": (0.9, 0.8),
    "foot": (0.9, 0.9),
}


def test_held_out_precision_and_recall(detector) -> None:
    recs = [load_recording(p) for p in sorted(RECORDINGS.glob("*.npz"))]
    scores = detect.evaluate_detector(recs, detector, frames=slice(None, None, 3))
    assert scores["frames"] == sum(math.ceil(len(r) / 3) for r in recs)
    for label, (precision, recall) in HELD_OUT_FLOOR.items():
        assert scores[label]["precision"] >= precision, (label, scores[label])
        assert scores[label]["recall"] >= recall, (label, scores[label])
