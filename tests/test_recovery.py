"""Recovering a lost limb: the unexplained patch of the subject, the grid poses through it, and a
tracker that finds a forearm again that its start missed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.test_limb_poses import raised_arm_recording, track_without_start_restarts
from tracker.io.recording import JOINT_NAMES, load_recording
from tracker.model.body import BodyModel
from tracker.model.limb_poses import RESTART_JOINTS
from tracker.model.skeleton import DOF_NAMES
from tracker.params import TrackerParams
from tracker.search.recovery import limb_grids, recovery_candidates, unexplained_patch
from tracker.tracker import Tracker

T = 0.1


def test_the_patch_is_the_largest_unexplained_piece_of_the_subject_without_edge_slivers() -> None:
    residual = np.full((40, 60), np.nan, np.float32)
    subject = np.zeros((40, 60), np.float32)
    subject[5:35, 10:50] = 3.0
    residual[5:35, 10:50] = 0.01  # explained
    residual[5:35, 10] = -T  # a one-pixel sliver along the edge
    residual[10:16, 20:26] = -T  # subject, no body: 36 px
    residual[20:24, 30:34] = T  # body 10+ cm behind the subject: 16 px
    residual[0:4, 0:30] = T  # body on background: not the subject's
    patch = unexplained_patch(residual, subject, T, min_px=20)
    assert patch is not None and patch.sum() == 36 and patch[10:16, 20:26].all()
    assert unexplained_patch(residual, subject, T, min_px=40) is None
    residual[10:16, 20:26] = 0.01
    behind = unexplained_patch(residual, subject, T, min_px=10)
    assert behind is not None and behind.sum() == 16


def test_the_grid_poses_nearest_a_limbs_points_put_that_limb_there() -> None:
    model = BodyModel()
    grids = limb_grids(model)
    assert [len(g.poses) for g in grids] == [6120, 1575, 6120, 1575]
    state = model.standing_state(position=(0.0, 0.0, 3.0))
    truth = state.copy()
    rng = np.random.default_rng(1)
    g = grids[2]  # right arm
    truth[g.dofs] = g.poses[rng.integers(len(g.poses))] + rng.uniform(-0.1, 0.1, len(g.dofs))
    # The subject's points along the true forearm and upper arm, seen as a depth image.
    at = model.joints(truth[None])[0][RESTART_JOINTS[2]]
    along = np.linspace(0, 1, 30)[:, None]
    points = np.concatenate([a + along * (b - a) for a, b in zip(at[:-1], at[1:], strict=True)])

    class Pinhole:  # back-projects exactly the points above
        def backproject(self, depth: np.ndarray) -> np.ndarray:
            out = np.zeros(depth.shape + (3,))
            out[0, : len(points)] = points
            return out

    patch = np.zeros((1, len(points)), bool)
    patch[0] = True
    found = recovery_candidates(model, grids, state, patch, np.ones((1, len(points))), Pinhole(), keep=4)
    assert found[0][0] == 2 and sum(len(p) for _, _, p in found) == 4
    states = np.repeat(state[None], len(found[0][2]), axis=0)
    states[:, found[0][1]] = found[0][2]
    best = model.joints(states[:1])[0][RESTART_JOINTS[2]]
    assert np.linalg.norm(best - at, axis=1).max() < 0.12  # within a grid step of the truth


def test_tracking_finds_a_forearm_again_that_the_start_left_wrong(tmp_path: Path) -> None:
    gt = raised_arm_recording(tmp_path / "raised.npz", frames=3)
    wrist = JOINT_NAMES.index("right_wrist")
    errors, velocities = {}, []
    for px in (30, 0):
        joints = track_without_start_restarts(tmp_path / "raised.npz", {"recover_px": px},
                                              velocities if px else None)  # fmt: skip
        errors[px] = [np.linalg.norm(j - gt, axis=1) for j in joints]
    assert errors[30][0][wrist] > 0.3  # the start without restarts misses it
    assert errors[30][1].max() < 0.1  # found on the next frame
    assert errors[30][2].max() < 0.06  # every joint, a frame later
    assert min(e[wrist] for e in errors[0]) > 0.3
    # The forearm's jump onto the patch was a find, not a motion: no velocity to carry it on.
    elbow = [i for i, name in enumerate(DOF_NAMES) if name.startswith("r_elbow")]
    assert elbow and not velocities[1][elbow].any()


def test_the_recovery_works_on_a_half_resolution_likelihood(tmp_path: Path) -> None:
    """The patch is looked for in the likelihood's image, however `likelihood.downsample` sizes it
    (it was compared with the sensor's image, and tracking stopped with an error)."""
    gt = raised_arm_recording(tmp_path / "raised.npz", frames=2)
    recording = load_recording(tmp_path / "raised.npz")
    params = TrackerParams.from_dict({"init": {"fit_body": False, "limb_restarts": 0},
                                      "likelihood": {"downsample": 2},
                                      "evidence": {"use": False}})  # fmt: skip
    tracker = Tracker(params)
    errors = [np.linalg.norm(tracker.step(recording.frame(i)).estimate.joints - gt, axis=1) for i in range(2)]
    tracker.close()
    wrist = JOINT_NAMES.index("right_wrist")
    assert max(e[wrist] for e in errors) < 0.1
