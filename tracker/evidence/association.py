"""Data association: which detections to believe, and for which part.

Detections carry only a position and a class. Those the current estimate already explains (its
part is near) are pruned; the rest are expanded into correspondences (a hand detection may be
either hand, unless it lies on one hand's wrist-to-fingertip span). Then, one detection at a
time, the pose is moved to it by evidence propagation for each of its correspondences, hill
climbed from there, and the best of them kept only if the full objective beats the best so far
(by a margin, so that noise-level gains do not move limbs), so a false detection (on the floor,
on the torso) costs a few hypotheses and changes nothing.

States are judged by the depth objective plus the detections' support: each detection
its part explains (within the pruning radius, Gaussian falloff) adds `support_nats` times its
score. Where the depth cannot tell two poses apart (an arm behind the torso seen from the side
scores the same in front of it) the detection decides; a false one never outweighs the pixels a
limb moved onto it leaves unexplained.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tracker.evidence.propagate import (
    Anchor,
    anchor_group_positions,
    anchor_positions,
    anchors,
    propagate,
    span_distance,
)
from tracker.model.body import BodyModel
from tracker.observe.detect import Detection
from tracker.params import EvidenceParams
from tracker.search.climb import Objective, SearchResult

# start state, the part moved, what to add to the objective -> the climb's result (its score
# with that addition)
# (start, anchor, backing objective, the detection's position) -> the searched proposal
Climb = Callable[[np.ndarray, Anchor, Objective, np.ndarray], SearchResult]

STATUSES = ("accepted", "rejected", "pruned", "ignored")


@dataclass
class Proposal:
    """One correspondence tried: the detection explained by `part`."""

    part: str
    propagated: np.ndarray  # (D,) posterior mode of the evidence update
    state: np.ndarray  # (D,) after hill climbing from it
    score: float  # depth (and prior) objective of `state`, without the detections' support
    accepted: bool
    hypotheses: int


@dataclass
class DetectionOutcome:
    """What association made of one detection.

    status: "accepted" (a correspondence raised the objective and was kept), "rejected" (every
    one tried lowered it), "pruned" (already explained by `part`), "ignored" (score below the
    threshold, or over the per-frame budget of correspondences).
    """

    detection: Detection
    status: str
    part: str | None  # the part that explains it (pruned, accepted) or was nearest
    distance_m: float  # from the detection to that part's anchor before association
    proposals: list[Proposal] = field(default_factory=list)


@dataclass
class Association:
    state: np.ndarray
    score: float
    outcomes: list[DetectionOutcome]
    hypotheses: int


def associate(model: BodyModel, detections: list[Detection], state: np.ndarray, score: float,
              climb: Climb, params: EvidenceParams,
              image_size: tuple[int, int] | None = None) -> Association:
    """Prune, expand and test the detections against the best state of the hill climb. Given
    the image's (width, height), detections within `border_px` of its edge are ignored: an arm
    cut by the edge of the view ends there too, and a hand placed there would be wrong."""
    by_label = anchors(model)
    best, best_score, hypotheses = state.copy(), float(score), 0

    def nearest(det: Detection, pose: np.ndarray, skip: set[str]) -> list[tuple[float, Anchor]]:
        found = [(float(np.linalg.norm(anchor_positions(model, pose[None], a)[0] - det.position)), a)
                 for a in by_label[det.label] if a.name not in skip]
        return sorted(found, key=lambda t: t[0])

    outcomes: list[DetectionOutcome] = []
    explained: set[str] = set()
    judged: list[Detection] = []
    for det in detections:
        ranked = nearest(det, best, set())
        dist, anchor = ranked[0]
        if det.score < params.min_score or _at_border(det, image_size, params.border_px):
            outcomes.append(DetectionOutcome(det, "ignored", anchor.name, dist))
            continue
        judged.append(det)
        if params.prune and dist < _radius(det, params) and anchor.name not in explained:
            explained.add(anchor.name)
            outcomes.append(DetectionOutcome(det, "pruned", anchor.name, dist))
        else:
            outcomes.append(DetectionOutcome(det, "pending", anchor.name, dist))

    backing = support(model, judged, params)
    best_support = float(backing(best[None])[0])
    budget = params.max_candidates
    for out in sorted((o for o in outcomes if o.status == "pending"), key=lambda o: -o.detection.score):
        det = out.detection
        ranked = nearest(det, best, explained)
        if params.prune and ranked and ranked[0][0] < _radius(det, params):
            # An accepted correspondence moved this detection's part onto it.
            out.status, out.part = "pruned", ranked[0][1].name
            explained.add(ranked[0][1].name)
            continue
        ranked = _on_span(model, det, best, ranked, params)
        # Every correspondence of the detection starts from the same best state; the one that
        # scores most is kept if it beats that state. (Keeping the first that beats it, the
        # nearest hand, put a hidden left hand on the right hand's detection while the right
        # hand, raised and lost, would have scored more there.)
        tried: list[tuple[float, float]] = []  # per proposal: objective with support, support
        for _, anchor in ranked:
            if budget <= 0:
                break
            budget -= 1
            moved = propagate(model, best, anchor, np.asarray(det.position), params)
            climbed = climb(moved.state, anchor, backing, np.asarray(det.position))
            hypotheses += climbed.hypotheses
            climbed_support = float(backing(climbed.state[None])[0])
            out.proposals.append(Proposal(anchor.name, moved.state, climbed.state,
                                          climbed.score - climbed_support,  # depth and prior alone
                                          False, climbed.hypotheses))
            tried.append((climbed.score, climbed_support))
        if tried:
            k = int(np.argmax([total for total, _ in tried]))
            if tried[k][0] > best_score + best_support + params.min_gain:
                won = out.proposals[k]
                won.accepted = True
                best, best_score, best_support = won.state.copy(), won.score, tried[k][1]
                out.status, out.part = "accepted", won.part
                explained.add(won.part)
        if out.status == "pending":
            out.status = "rejected" if out.proposals else "ignored"
    return Association(best, best_score, outcomes, hypotheses)


def support(model: BodyModel, detections: list[Detection], params: EvidenceParams) -> Objective:
    """How much the detections back each of N states (nats, (N,)), as an objective to add: an
    anchor backed by a detection of its label adds `support_nats` x score x exp(-d^2 / 2 r^2), r
    its pruning radius. Each detection backs one anchor and each anchor takes one detection,
    matched for the most support: two hand detections on one hand count once, and one hand
    detection cannot back both hands (which drew the other hand onto it when it was hidden)."""
    by_label = anchors(model)
    labels = sorted({d.label for d in detections}) if params.support_nats else []
    group = [a for label in labels for a in by_label[label]]
    of_label = {}
    for label in labels:
        dets = [d for d in detections if d.label == label]
        of_label[label] = (np.array([d.position for d in dets]),  # K x 3
                           params.support_nats * np.array([d.score for d in dets]),
                           _radius(dets[0], params),
                           [j for j, a in enumerate(group) if a.label == label])  # its anchors

    def backing(states: np.ndarray) -> np.ndarray:
        total = np.zeros(len(states))
        if not group:
            return total
        seen = anchor_group_positions(model, states, group)  # N x A x 3
        for label in labels:
            where, weight, r, cols = of_label[label]
            d2 = ((seen[:, cols, None] - where[None, None]) ** 2).sum(-1)  # N x A x K
            total += matched_support(weight * np.exp(-0.5 * d2 / r**2))
        return total

    return backing


def matched_support(weights: np.ndarray) -> np.ndarray:
    """(N, A, K) support of anchor a by detection k -> (N,) the most of it a one-to-one matching
    gives (an anchor may go unmatched). Exhaustive: a label has at most two anchors."""
    n, a, k = weights.shape
    padded = np.concatenate([weights, np.zeros((n, a, 1))], axis=2)  # column k: no detection
    best = np.zeros(n)
    for choice in itertools.product(range(k + 1), repeat=a):
        taken = [c for c in choice if c < k]
        if len(taken) == len(set(taken)):
            best = np.maximum(best, sum(padded[:, i, c] for i, c in enumerate(choice)))
    return best


def _on_span(model: BodyModel, det: Detection, pose: np.ndarray, ranked: list[tuple[float, Anchor]],
             params: EvidenceParams) -> list[tuple[float, Anchor]]:
    """The correspondences worth trying: only the part whose span (a hand's wrist to fingertip)
    the detection lies on, where there is one. A hand seen curled or foreshortened puts its
    extremum near the wrist, far from the anchor; offered to the other hand as well, it drew that
    hand, lost elsewhere, onto this one."""
    position = np.asarray(det.position)
    near = sorted((span_distance(model, pose, a, position), i) for i, (_, a) in enumerate(ranked)
                  if a.span is not None)
    if near and near[0][0] < _radius(det, params):
        return [ranked[near[0][1]]]
    return ranked


def _radius(det: Detection, params: EvidenceParams) -> float:
    """Within this of its part a detection counts as explained."""
    return params.prune_foot_m if det.label == "foot" else params.prune_m


def _at_border(det: Detection, image_size: tuple[int, int] | None, border_px: int) -> bool:
    """Whether a detection's pixel lies within `border_px` of the image's edge."""
    if image_size is None:
        return False
    u, v = det.pixel
    width, height = image_size
    return min(u, v, width - 1 - u, height - 1 - v) < border_px

