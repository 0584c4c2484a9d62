"""The local search on a toy chain: it takes the chain it is given, not the body's."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from tracker.model.skeleton import Chain, Dof
from tracker.params import SearchParams
from tracker.search.climb import hill_climb, moving_parts, search_steps

# A planar toy: a base sliding along x, a two-link branch "a" and a one-link branch "b" hanging
# off it; every link 1 m long, angles about z. Branch b's hinge is limited to +-0.2 rad.
TOY = Chain(
    part_names=("base", "a1", "a2", "b1"),
    parents=(-1, 0, 1, 0),
    dofs=(
        Dof("base.x", 0, "t", (1.0, 0.0, 0.0), -1.0, 1.0),
        Dof("a1.angle", 1, "axis", (0.0, 0.0, 1.0), -np.pi, np.pi),
        Dof("a2.angle", 2, "axis", (0.0, 0.0, 1.0), -np.pi, np.pi),
        Dof("b1.angle", 3, "axis", (0.0, 0.0, 1.0), -0.2, 0.2),
    ),
    trunk=frozenset({0}),
)


def _tips(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) ends of branches a and b."""
    x, t1, t2, t3 = states.T
    base = np.stack([x, np.zeros_like(x)], axis=1)
    a = base + np.stack([np.cos(t1) + np.cos(t1 + t2), np.sin(t1) + np.sin(t1 + t2)], axis=1)
    b = base + np.stack([np.cos(np.pi + t3), np.sin(np.pi + t3)], axis=1)
    return a, b


def test_the_chain_gives_steps_by_branch_and_the_parts_each_moves() -> None:
    steps = search_steps(TOY)
    assert [[m.dof for m in step] for step in steps] == [[0], [1, 3], [2]]  # trunk, then depth by depth
    assert moving_parts(TOY, [np.eye(4)[1]]) == {1, 2}
    assert moving_parts(TOY, [np.eye(4)[0]]) == {0, 1, 2, 3}
    assert TOY.branch_of(2) == "a1" and TOY.branch_of(0) == "trunk"


def test_the_climb_finds_the_toy_chains_best_pose_inside_its_limits() -> None:
    truth = np.array([0.3, 0.6, -0.9, 0.5])  # b1 wants 0.5 but may go to 0.2 only
    target_a, target_b = (tip[0] for tip in _tips(truth[None]))
    tried: list[np.ndarray] = []

    def objective(states: np.ndarray) -> np.ndarray:
        tried.append(states)
        a, b = _tips(states)
        return -100.0 * (np.sum((a - target_a) ** 2, axis=1) + np.sum((b - target_b) ** 2, axis=1))

    start = truth + np.array([-0.1, 0.25, -0.25, 0.0])
    start[3] = 0.0
    params = SearchParams(coarse_rot_rad=0.35, coarse_trans_m=0.1, max_passes=10, min_gain=1e-6,
                          max_hypotheses=100_000, limb_poses=False)  # fmt: skip
    result = hill_climb(objective, start, TOY, params)
    every = np.concatenate(tried[: len(tried)])
    assert np.all(every >= TOY.lower - 1e-12) and np.all(every <= TOY.upper + 1e-12)
    assert abs(result.state[3] - 0.2) < 1e-9  # held at its limit
    # The bounded optimum, from a gradient method started at the truth (b1 pulls the base along).
    bounds = list(zip(TOY.lower, TOY.upper, strict=True))
    best = minimize(lambda s: -objective(s[None])[0], truth, bounds=bounds)
    np.testing.assert_allclose(result.state, best.x, atol=0.04)
    assert result.score > -best.fun - 0.05, (result.score, -best.fun)
    assert result.score > float(objective(start[None])[0]) + 10.0
    assert all(b >= a for a, b in zip(result.pass_scores, result.pass_scores[1:], strict=False))
    assert result.hypotheses == len(every)


def test_the_budget_of_the_parameters_stops_the_climb() -> None:
    params = SearchParams(max_passes=10, min_gain=0.0, max_hypotheses=50, limb_poses=False)
    result = hill_climb(lambda s: -np.sum(s**2, axis=1), np.array([0.5, 1.0, 1.0, 0.1]), TOY, params)
    assert 50 <= result.hypotheses < 50 + 2 * 13  # stops after the step that crossed it
