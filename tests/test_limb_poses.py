"""Canonical limb poses: the start's arm poses cover where an arm can be, and an automatic start
finds a raised forearm by climbing each limb again from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import INTR, SENSOR

from tracker.bench.synth import Scene, plane_depths
from tracker.io.recording import JOINT_NAMES, load_recording, save_recording
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.limb_poses import LIMB_LIBRARY, RESTART_LIBRARY, arm_joints
from tracker.model.skeleton import LOWER, UPPER, dof_index
from tracker.params import TrackerParams
from tracker.tracker import Tracker


def arm_features(model: BodyModel, side: str, dofs: list[int], values: np.ndarray) -> np.ndarray:
    """Elbow and wrist relative to the shoulder, for arm values set on the standing pose."""
    states = np.repeat(model.standing_state()[None], len(values), axis=0)
    states[:, dofs] = values
    at = model.joints(states)
    shoulder, elbow, wrist = (at[:, j] for j in arm_joints(side))
    return np.hstack([elbow - shoulder, wrist - shoulder])


@pytest.mark.parametrize("side, k", [("l", 0), ("r", 2)])
def test_the_start_arm_poses_cover_every_reachable_arm(side: str, k: int) -> None:
    model = BodyModel()
    dofs, poses = RESTART_LIBRARY[k]
    assert len(poses) == 32 and np.all(poses >= LOWER[dofs]) and np.all(poses <= UPPER[dofs])
    rng = np.random.default_rng(0)
    arms = rng.uniform(LOWER[dofs], UPPER[dofs], (3000, len(dofs)))
    arms = arms[np.linalg.norm(arms[:, :3], axis=1) <= np.pi]
    near = np.linalg.norm(arm_features(model, side, dofs, arms)[:, None]
                          - arm_features(model, side, dofs, poses)[None], axis=2).min(axis=1)  # fmt: skip
    # Elbow and wrist together (6-D): about 0.24 m to the nearest pose for half of all arms.
    assert near.max() < 0.40 and np.median(near) < 0.26
    # The first is the arm hanging down, as it stands.
    hanging = arm_features(model, side, dofs, model.standing_state()[dofs][None])
    assert np.linalg.norm(arm_features(model, side, dofs, poses[:1]) - hanging) < 0.1


def test_every_frame_keeps_the_plain_library() -> None:
    assert [len(p) for _, p in LIMB_LIBRARY] == [24, 16, 24, 16]
    assert [len(d) for d, _ in LIMB_LIBRARY] == [3, 3, 3, 3]


def raised_arm_recording(path: Path, frames: int = 1) -> np.ndarray:
    """Standing still, the right upper arm held forward and the forearm raised."""
    model = BodyModel()
    state = model.standing_state(position=(0.0, 0.07, 3.2), yaw=0.2)
    for name, value in {"r_shoulder.rx": -1.5, "r_elbow.flex": 1.5, "r_elbow.twist": 1.2}.items():
        state[dof_index(name)] = value
    renderer = make_renderer(INTR, ErrorModel(), "gl", batch=1)
    renderer.set_mesh(model.display_mesh)
    body = renderer.render_depth(model.skin_matrices(state[None]))[0]
    renderer.close()
    background = plane_depths(Scene(camera_height_m=1.0, camera_tilt_deg=0.0, wall_distance_m=4.5), INTR)
    depth = np.where((body > 0) & (body < background), body, background)
    gt = model.joints(state[None]).astype(np.float32)
    depths = np.repeat(np.round(depth * 1000).astype(np.uint16)[None], frames, axis=0)
    meta = {"sensor": "test", "fps": 25.0, "source": "test"}
    save_recording(path, depth=depths, intrinsics=SENSOR.intrinsics(), timestamps=np.arange(frames) / 25.0,
                   meta=meta, gt_joints=np.repeat(gt, frames, axis=0),
                   gt_joint_names=list(JOINT_NAMES))  # fmt: skip
    return gt[0]


def test_an_automatic_start_finds_an_arm_held_forward_with_the_forearm_up(tmp_path: Path) -> None:
    gt = raised_arm_recording(tmp_path / "raised.npz")
    frame = load_recording(tmp_path / "raised.npz").frame(0)
    errors = {}
    for restarts in (32, 0):
        params = TrackerParams.from_dict({"init": {"fit_body": False, "limb_restarts": restarts},
                                          "evidence": {"use": False}})  # fmt: skip
        tracker = Tracker(params)
        errors[restarts] = np.linalg.norm(tracker.step(frame).estimate.joints - gt, axis=1)
        tracker.close()
    wrist = JOINT_NAMES.index("right_wrist")
    elbow = JOINT_NAMES.index("right_elbow")
    # The raised forearm is found (wrist and elbow within about 5 cm). The start's climbs end
    # in different optima for changes as small as the render batch size; in some the shoulder
    # joint (the clavicle's turn) stays up to 7 cm off, hence the looser bound on the rest.
    assert errors[32][[elbow, wrist]].max() < 0.06
    assert errors[32].max() < 0.08
    # Without climbing the limbs again the arm stays where the standing start's climb left it.
    assert errors[0][wrist] > 0.3


def track_without_start_restarts(path: Path, search: dict,
                                 velocities: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Joints of every frame of the recording at `path`, model-based, with the given search
    parameters and a start that climbs no limb again (so it misses a raised forearm); the
    tracker's velocity after each frame is appended to `velocities` if given."""
    recording = load_recording(path)
    params = TrackerParams.from_dict({"init": {"fit_body": False, "limb_restarts": 0},
                                      "search": search, "evidence": {"use": False}})  # fmt: skip
    tracker = Tracker(params)
    joints = []
    for i in range(len(recording)):
        joints.append(tracker.step(recording.frame(i)).estimate.joints)
        if velocities is not None:
            velocities.append(tracker.velocity.copy())
    tracker.close()
    return joints


@pytest.mark.slow  # 20+ s of hill climbing for an option that is off by default
def test_restarts_while_tracking_find_the_limb_a_start_missed(tmp_path: Path) -> None:
    gt = raised_arm_recording(tmp_path / "raised.npz", frames=3)
    wrist = JOINT_NAMES.index("right_wrist")
    errors = {}
    for every in (1, 0):
        # A start without restarts leaves the raised forearm wrong (test above); with one limb
        # restarted per frame, frame 2 is the right arm's turn (left arm, left leg, right arm).
        joints = track_without_start_restarts(tmp_path / "raised.npz",
                                              {"restart_every": every, "recover_px": 0})  # fmt: skip
        errors[every] = [float(np.linalg.norm(j[wrist] - gt[wrist])) for j in joints]
    assert errors[1][0] > 0.3 and errors[1][2] < 0.06
    assert min(errors[0]) > 0.3
