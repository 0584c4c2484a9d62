"""Left/right flips: counted only where swapping the sides fits the truth much better."""

import numpy as np

from tracker.evaluate.flips import count_flips, flipped_frames, swap_sides
from tracker.io.recording import JOINT_NAMES


def _walker(n: int = 30) -> np.ndarray:
    """(n, 16, 3) joints of a body whose left side is 0.2 m to the camera's right of its right side."""
    rng = np.random.default_rng(0)
    base = rng.normal(0.0, 0.3, (16, 3)) + np.array([0.0, 0.0, 3.0])
    for j, name in enumerate(JOINT_NAMES):
        if name.startswith(("left_", "right_")):
            base[j, 0] = 0.2 if name.startswith("left_") else -0.2
    drift = np.linspace(0.0, 0.5, n)[:, None, None] * np.array([1.0, 0.0, 0.0])
    return base[None] + drift


def test_swapping_twice_gives_the_joints_back() -> None:
    joints = _walker()
    once = swap_sides(joints)
    assert not np.allclose(once, joints)
    np.testing.assert_array_equal(swap_sides(once), joints)
    legs = swap_sides(joints, "legs")
    left_hand = JOINT_NAMES.index("left_wrist")
    np.testing.assert_array_equal(legs[:, left_hand], joints[:, left_hand])


def test_flipped_frames_are_found_and_ordinary_errors_are_not() -> None:
    truth = _walker()
    rng = np.random.default_rng(1)
    estimate = truth + rng.normal(0.0, 0.03, truth.shape)  # a 5 cm miss is no flip
    assert count_flips(estimate, truth) == {"body": 0, "arms": 0, "legs": 0}
    flipped = [4, 5, 6, 20]
    estimate[flipped] = swap_sides(estimate[flipped])
    assert np.flatnonzero(flipped_frames(estimate, truth)).tolist() == flipped
    # A whole-body swap also swaps each pair of limbs.
    assert count_flips(estimate, truth) == {"body": 4, "arms": 4, "legs": 4}


def test_crossed_legs_count_as_a_legs_flip_only() -> None:
    truth = _walker()
    estimate = truth.copy()
    estimate[10:13] = swap_sides(truth[10:13], "legs")
    assert count_flips(estimate, truth) == {"body": 0, "arms": 0, "legs": 3}


def test_a_missing_estimate_is_not_a_flip() -> None:
    truth = _walker(5)
    estimate = np.full_like(truth, np.nan)
    assert not flipped_frames(estimate, truth).any()
