"""End moves: each moves a hand or foot along one axis, or swings the elbow or knee about it;
the held root moves shift the root with the limbs' joints kept in place."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.io.recording import JOINT_NAMES
from tracker.model.body import BodyModel
from tracker.model.skeleton import BODY_CHAIN, N_DOF, dof_index
from tracker.params import SearchParams
from tracker.search.climb import hill_climb, search_steps
from tracker.search.end_moves import end_steps, held_root_steps

MODEL = BodyModel()
ENDS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")
MIDS = ("left_elbow", "right_elbow", "left_knee", "right_knee")


def _bent_pose() -> np.ndarray:
    state = MODEL.standing_state(position=np.array([0.0, 0.0, 3.0]))
    for name, value in (("l_elbow.flex", 0.8), ("r_elbow.flex", 1.1), ("l_knee.flex", 0.6),
                        ("r_knee.flex", 0.4), ("l_shoulder.rx", -0.5), ("r_hip.rx", -0.4)):  # fmt: skip
        state[dof_index(name)] = value
    return state


@pytest.mark.parametrize("axis", range(3))
def test_an_end_move_moves_only_its_end_along_its_axis(axis: int) -> None:
    state = _bent_pose()
    step = end_steps(MODEL, state, set(range(N_DOF)), per_unit_m=0.1)[axis]
    assert len(step) == 4  # one per limb
    before = MODEL.joints(state[None])[0]
    for move, end in zip(step, ENDS, strict=True):
        after = MODEL.joints((state + 0.05 * move.direction)[None])[0]  # 0.5 cm asked
        shift = after[JOINT_NAMES.index(end)] - before[JOINT_NAMES.index(end)]
        expected = np.zeros(3)
        expected[axis] = 0.005
        assert np.linalg.norm(shift - expected) < 0.0005
        others = [j for j, name in enumerate(JOINT_NAMES) if name not in (end, *MIDS)]
        assert np.abs(after[others] - before[others]).max() < 1e-9


def test_a_swing_moves_the_elbow_or_knee_and_holds_the_end() -> None:
    state = _bent_pose()
    swing = end_steps(MODEL, state, set(range(N_DOF)), per_unit_m=0.1)[3]
    before = MODEL.joints(state[None])[0]
    for move, end, mid in zip(swing, ENDS, MIDS, strict=True):
        after = MODEL.joints((state + 0.05 * move.direction)[None])[0]
        moved = np.linalg.norm(after[JOINT_NAMES.index(mid)] - before[JOINT_NAMES.index(mid)])
        held = np.linalg.norm(after[JOINT_NAMES.index(end)] - before[JOINT_NAMES.index(end)])
        assert moved == pytest.approx(0.005, rel=0.05)
        assert held < 0.0005


def test_only_limbs_whose_freedoms_are_climbed_get_end_moves() -> None:
    arm = {dof_index(f"r_shoulder.{a}") for a in ("rx", "ry", "rz")} | {dof_index("r_elbow.flex")}
    steps = end_steps(MODEL, _bent_pose(), arm, per_unit_m=0.1)
    assert [len(step) for step in steps] == [1, 1, 1, 1]
    assert set(np.flatnonzero(steps[0][0].direction)) <= arm
    assert end_steps(MODEL, _bent_pose(), arm - {dof_index("r_elbow.flex")}, 0.1) == []


def test_end_moves_bring_a_hand_to_a_target_that_single_joints_reach_slowly() -> None:
    """A hand 7 cm from where it should be, the objective its distance: with the end moves the
    climb gets there, turning one joint at a time it stalls on the way."""
    start = _bent_pose()
    wrist = JOINT_NAMES.index("right_wrist")
    target = MODEL.joints(start[None])[0, wrist] + np.array([0.05, 0.05, 0.0])
    arm = [dof_index(f"r_shoulder.{a}") for a in ("rx", "ry", "rz")] + [dof_index("r_elbow.flex")]

    def objective(states: np.ndarray) -> np.ndarray:
        return -np.linalg.norm(MODEL.joints(states)[:, wrist] - target, axis=1) * 1000

    def climb(with_end: bool) -> float:
        params = SearchParams(coarse_points=6, coarse_rot_rad=0.35, coarse_trans_m=0.08, fine_points=4,
                              fine_fraction=0.25, max_passes=3, min_gain=0.0, max_hypotheses=10_000,
                              pass_shrink=1.0, limb_poses=False)
        result = hill_climb(objective, start, BODY_CHAIN, params, steps=search_steps(BODY_CHAIN, arm),
                            extra_steps=(lambda s: end_steps(MODEL, s, set(arm), 0.15 / 0.35))
                            if with_end else None)  # fmt: skip
        return -result.score

    plain, with_end = climb(False), climb(True)
    assert with_end < 5.0  # mm
    assert plain > 15.0


@pytest.mark.parametrize("axis", range(3))
def test_a_held_root_move_shifts_the_trunk_and_keeps_hands_and_feet_nearer(axis: int) -> None:
    """Bones keep their lengths, so a joint is held only where its bone lies across the move:
    sideways every limb joint stays within a quarter of the root's shift; up and down the legs,
    nearly straight, must mostly follow, and the hands and feet still move half as far or less."""
    state = _bent_pose()
    steps = held_root_steps(MODEL, state, per_unit_m=0.1)
    assert len(steps) == 3 and all(len(step) == 1 for step in steps)
    before = MODEL.joints(state[None])[0]
    after = MODEL.joints((state + 0.2 * steps[axis][0].direction)[None])[0]  # 2 cm asked
    expected = np.zeros(3)
    expected[axis] = 0.02
    for name in ("pelvis", "neck", "head"):
        j = JOINT_NAMES.index(name)
        assert np.linalg.norm(after[j] - before[j] - expected) < 1e-3
    moved = {name: np.linalg.norm(after[JOINT_NAMES.index(name)] - before[JOINT_NAMES.index(name)])
             for name in (*ENDS, *MIDS)}  # fmt: skip
    assert np.mean([moved[name] for name in ENDS]) < 0.01
    if axis == 0:
        assert max(moved.values()) < 0.005
