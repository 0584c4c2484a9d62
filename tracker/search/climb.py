"""Local hill climbing over the pose, from the root of the chain outward.

For each degree of freedom a coarse grid of perturbations is scored, then a finer grid around
the best. Limbs on different branches (head, two arms, two legs) touch different pixels, so
their degrees of freedom at the same depth in their branch are searched in one batch and
their best moves combined; the trunk's are searched one at a time. Passes repeat while the
objective improves and the hypothesis budget lasts. The best state never gets worse.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tracker.model.limb_poses import Library, try_limb_poses
from tracker.model.skeleton import Chain
from tracker.params import SearchParams

Objective = Callable[[np.ndarray], np.ndarray]  # N x D states -> N scores (higher is better)
# The same scores for N states that differ from a base state only in the parts named: lets a
# renderer draw the rest of the body once per batch instead of once per hypothesis.
MovingObjective = Callable[[np.ndarray, np.ndarray, frozenset[int]], np.ndarray]


def moving_parts(chain: Chain, directions: list[np.ndarray]) -> frozenset[int]:
    """Parts whose pose changes when the state moves along any of these directions."""
    parts: set[int] = set()
    for direction in directions:
        for d in np.flatnonzero(direction):
            parts |= chain.descendants(chain.dofs[d].part)
    return frozenset(parts)


@dataclass(frozen=True)
class Move:
    """A direction in state space searched as one coordinate; `dof` sets its grid width."""

    dof: int
    direction: np.ndarray


def _unit(n_dof: int, d: int) -> np.ndarray:
    v = np.zeros(n_dof)
    v[d] = 1.0
    return v


def search_steps(chain: Chain, dofs: list[int] | None = None) -> list[list[Move]]:
    """Moves grouped into steps: trunk ones alone, then the branches' degrees of freedom side by
    side, one per branch, from where it leaves the trunk outward."""
    n = chain.n_dof
    dofs = list(range(n)) if dofs is None else dofs
    trunk: list[list[Move]] = []
    branches: dict[str, list[int]] = {}
    for d in dofs:
        b = chain.branch_of(chain.dofs[d].part)
        if b != "trunk":
            branches.setdefault(b, []).append(d)
            continue
        trunk.append([Move(d, _unit(n, d))])
    depth = max((len(v) for v in branches.values()), default=0)
    limbs = [[Move(v[r], _unit(n, v[r])) for v in branches.values() if r < len(v)] for r in range(depth)]
    return trunk + limbs


@dataclass
class SearchResult:
    state: np.ndarray
    score: float
    pass_scores: list[float]  # best objective after each pass (first entry: the start)
    hypotheses: int
    tried_states: list[np.ndarray] = field(default_factory=list)
    tried_scores: list[np.ndarray] = field(default_factory=list)
    cost: float = float("nan")  # the ICP solver's objective at `state` (nats); NaN from the climb

    def best_tried(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k best distinct hypotheses evaluated, best first."""
        states = np.concatenate(self.tried_states)
        scores = np.concatenate(self.tried_scores)
        order = np.argsort(-scores, kind="stable")[: 4 * k]
        _, first = np.unique(np.round(states[order], 6), axis=0, return_index=True)
        keep = order[np.sort(first)][:k]
        return states[keep], scores[keep]


def hill_climb(
    objective: Objective,
    start: np.ndarray,
    chain: Chain,
    params: SearchParams,
    *,
    limb_library: Library | None = None,
    steps: list[list[Move]] | None = None,
    moving_objective: MovingObjective | None = None,
    extra_steps: Callable[[np.ndarray], list[list[Move]]] | None = None,
) -> SearchResult:
    """Maximise `objective` from `start` by coordinate-wise grid search over `chain`'s freedoms,
    inside their limits, with the grids, passes and budget of `params`.

    Each pass after the first narrows the grids by `params.pass_shrink`, so later passes refine.
    With `params.limb_poses`, the canonical whole-limb poses of `limb_library` are tried first
    (see tracker.model.limb_poses). Given a `moving_objective`, each step's batch is scored with it
    (the same numbers, cheaper). `extra_steps` gives, from the best state at the start of each
    pass, moves that depend on the pose (see tracker.search.end_moves); they follow the fixed steps.
    """
    steps = search_steps(chain) if steps is None else steps
    lower, upper = chain.lower, chain.upper
    half = np.array([params.coarse_trans_m if d.kind == "t" else params.coarse_rot_rad for d in chain.dofs])
    best = np.clip(start, lower, upper).astype(np.float64)
    best_score = float(objective(best[None])[0])
    result = SearchResult(best, best_score, [best_score], 1, [best[None]], [np.array([best_score])])

    def score(states: np.ndarray, moving: frozenset[int] | None = None) -> np.ndarray:
        if moving is not None and moving_objective is not None:
            s = moving_objective(states, best, moving)
        else:
            s = objective(states)
        result.hypotheses += len(states)
        result.tried_states.append(states)
        result.tried_scores.append(s)
        return s

    if params.limb_poses and limb_library:
        limbs = moving_parts(chain, [_unit(chain.n_dof, d) for dofs, _ in limb_library for d in dofs])
        best, best_score = try_limb_poses(lambda states: score(states, limbs), best, best_score, limb_library)
    step_parts = [moving_parts(chain, [m.direction for m in step]) for step in steps]
    points_and_scales = ((params.coarse_points, 1.0), (params.fine_points, params.fine_fraction))
    for n_pass in range(params.max_passes):
        before = best_score
        narrowing = params.pass_shrink**n_pass
        extra = extra_steps(best) if extra_steps is not None else []
        pass_steps = list(zip(steps, step_parts, strict=True))
        pass_steps += [(step, moving_parts(chain, [m.direction for m in step])) for step in extra]
        for step, parts in pass_steps:
            for points, scale in points_and_scales:
                if points == 0 or result.hypotheses >= params.max_hypotheses:
                    continue
                offsets = np.linspace(-1.0, 1.0, points + (points % 2) + 1)
                offsets = offsets[offsets != 0.0]
                k = len(offsets)
                deltas = np.concatenate(
                    [np.outer(narrowing * scale * half[m.dof] * offsets, m.direction) for m in step]
                )
                cands = np.clip(best + deltas, lower, upper)
                s = score(cands, parts)
                i = int(np.argmax(s))
                combined, gains = best.copy(), 0
                for j0 in range(0, len(cands), k):
                    j = j0 + int(np.argmax(s[j0 : j0 + k]))
                    if s[j] > best_score:
                        combined, gains = combined + (cands[j] - best), gains + 1
                if s[i] > best_score:
                    best, best_score = cands[i].copy(), float(s[i])
                if gains > 1:  # differs from the best only in this step's parts
                    combined = np.clip(combined, lower, upper)
                    c = float(score(combined[None], parts)[0])
                    if c > best_score:
                        best, best_score = combined, c
        result.pass_scores.append(best_score)
        if best_score - before < params.min_gain or result.hypotheses >= params.max_hypotheses:
            break
    result.state, result.score = best, best_score
    return result
