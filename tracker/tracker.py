"""The model-based tracker: `Tracker(params).step(frame) -> FrameResult`.

Per frame: preprocess, predict with the constant-velocity prior, search for the pose that
maximises log P(z | X) + log P(X, V | X_{t-1}, V_{t-1}) (the 2010 hill climb, or the ICP solver of
tracker.search.solver whose few results the rendered likelihood judges: `search.method`), detect
heads, hands and feet, bring the detections the pose does not explain into it (evidence
propagation, a short climb or solve, kept only if the objective improves), and keep what the
debugger and the evaluator need in a FrameResult.
The first frame with a person (and any frame after the fit has been lost for a while) goes
through the automatic start instead of the prediction.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from tracker.evidence.association import Association, associate
from tracker.evidence.confidence import joint_confidence
from tracker.evidence.propagate import Anchor, chain_dofs
from tracker.io.recording import Frame
from tracker.likelihood.depth import DepthLikelihood
from tracker.model.body import BodyModel
from tracker.model.limb_poses import LIMB_LIBRARY, RESTART_LIBRARY, with_limb_poses
from tracker.model.shape import BodyShape
from tracker.model.skeleton import BODY_CHAIN, DOFS, N_DOF, PARENTS, TRUNK_PARTS, descendants
from tracker.model.skin import skin_vertices
from tracker.observe.detect import Detection
from tracker.observe.observation import Observation, observe
from tracker.observe.preprocess import Preprocessed
from tracker.params import EvidenceParams, SearchParams, TrackerParams
from tracker.result import NO_HYPOTHESES, Diagnostics, Estimate, FrameResult, Hypotheses
from tracker.search.climb import Move, Objective, SearchResult, hill_climb, search_steps
from tracker.search.end_moves import end_steps, held_root_steps
from tracker.search.prior import Gaussian, MotionPrior, predict, start_prior, wrap_yaw
from tracker.search.recovery import LimbGrid, limb_grids, recovery_candidates, unexplained_patch
from tracker.search.solver import PointTarget, Solver, SolverFrame, solver_frame
from tracker.search.start import height_scale, root_candidates, start_targets

_TRUNK_FREE = np.array([dof.part in TRUNK_PARTS for dof in DOFS])  # the root's and trunk's freedoms


def _gaussian(prior_fn: Objective | None) -> Gaussian | None:
    """The quadratic form of an objective that is the motion prior; None for any other."""
    return prior_fn.gaussian if isinstance(prior_fn, MotionPrior) else None


def unexplained_fraction(residual: np.ndarray, truncation: float) -> float:
    """Share of the pixels where body or subject is that the pose does not explain (off by the
    truncation or more). Sensor noise alone keeps it low even far away, unlike a mean error."""
    present = np.isfinite(residual)
    bad = present & (np.abs(np.nan_to_num(residual)) >= truncation * 0.999)
    return float(bad.sum() / max(int(present.sum()), 1))


# The body fit's trials: overall size, then arm and leg lengths, a step either way.
_FIT_TRIALS: tuple[tuple[str, float], ...] = (
    ("scale", 0.95), ("scale", 1.05), ("arms", 0.92), ("arms", 1.08), ("legs", 0.94), ("legs", 1.06),
)


def _fit_shape(shape: BodyShape, kind: str, factor: float) -> BodyShape:
    """One body-fit trial's shape: `shape` scaled overall, or its arms or legs."""
    if kind == "scale":
        return shape.scaled(factor)
    if kind == "arms":
        return shape.with_limbs(arm_factor=factor)
    return shape.with_limbs(leg_factor=factor)


class Tracker:
    """Tracks one person through a sequence of frames; holds the pose, velocity and body."""

    def __init__(self, params: TrackerParams | None = None, shape: BodyShape | None = None) -> None:
        self.params = params or TrackerParams()
        self.model = BodyModel(shape, self.params.likelihood.mesh_faces)
        self._fit_shape = shape is None and self.params.init.fit_body
        self.likelihood: DepthLikelihood | None = None
        self.state: np.ndarray | None = None
        self.velocity = np.zeros(N_DOF)
        self.previous: Preprocessed | None = None
        self.lost_count = 0
        self._grids: tuple[BodyModel, list[LimbGrid]] | None = None  # recovery's, for this body
        self._solver_view: SolverFrame | None = None  # the ICP solver's view of this frame
        self._solver_cache: Solver | None = None
        self._iterations = 0  # the solver's, this frame
        self._start_detections: list[Detection] = []  # what the start's solves are pulled towards

    @classmethod
    def resume(cls, params: TrackerParams, last: FrameResult, before: FrameResult | None = None) -> Tracker:
        """A tracker that carries on after `last` (and `before` it, for the velocity) as if it had
        tracked them: its pose, velocity, body and the preprocessing of the last frame."""
        tracker = cls(params, shape=last.estimate.body_shape)
        tracker.previous = last.diagnostics.preprocessed
        if last.has_estimate:
            tracker.state = last.estimate.state.copy()
            if before is not None and before.has_estimate:
                tracker.velocity = wrap_yaw(last.estimate.state - before.estimate.state)
        return tracker

    def set_params(self, params: TrackerParams) -> None:
        """New settings for the coming frames; the renderer is rebuilt when its settings change."""
        old = self.params
        self.params = params
        if self.likelihood is not None and (
            old.likelihood != params.likelihood or old.renderer != params.renderer
            or old.render_batch != params.render_batch
            or old.render_processes != params.render_processes
        ):
            self.likelihood.close()
            self.likelihood = None
        if old.likelihood.mesh_faces != params.likelihood.mesh_faces:
            self.model = BodyModel(self.model.shape, params.likelihood.mesh_faces)

    def reset(self) -> None:
        """Forget the pose: the next frame with a person starts afresh (the body is kept)."""
        self.state = None
        self.velocity = np.zeros(N_DOF)
        self.lost_count = 0

    def close(self) -> None:
        if self.likelihood is not None:
            self.likelihood.close()
            self.likelihood = None

    # --- one frame ---------------------------------------------------------------------

    def step(self, frame: Frame) -> FrameResult:
        """Track one frame, in the paper's order: (1) preprocess (planes, the subject) at the
        working resolution (tracker.observe.reduce); (2) detect heads, hands and feet; (3) search:
        the automatic start (`_start`), or predict with the constant-velocity prior and climb from
        there (`_track`); (4) bring the detections the pose does not explain into it
        (`_associate`); (5) judge the result: its likelihood apart from the prior, the residual,
        lost or tracking, and the velocity carried to the next frame. `observe` is (1) and (2),
        `track` the rest (tracker.pipeline runs them side by side)."""
        return self.track(self.observe(frame))

    def observe(self, frame: Frame) -> Observation:
        """Stages (1) and (2) of `step` (tracker.observe.observation); calls must come in frame order."""
        obs = observe(frame, self.params, self.previous)
        self.previous = obs.pre
        return obs

    def track(self, obs: Observation) -> FrameResult:
        """Stages (3)-(5) of `step` on an observation made by `observe`."""
        t0 = time.perf_counter()
        frame, pre, reduction, timings = obs.frame, obs.pre, obs.reduction, dict(obs.timings)
        if not obs.subject:
            self.reset()
            return self._empty(frame, pre, timings, reduction)
        detections = obs.detections
        lik = self._likelihood(frame)
        lik.set_frame(pre.subject_depth, obs.hiding)
        t1 = time.perf_counter()
        self._solver_cache, self._iterations = None, 0
        self._solver_view = obs.solver_view if self._icp else None
        if self._icp and self._solver_view is None:  # observed before the method was changed
            self._solver_view = solver_frame(frame, pre, self.params.solver)
        if self.state is None:
            self._start_detections = [d for d in detections if d.score >= self.params.evidence.min_score]
            result, prior_fn = self._start(pre, lik), None
            tracked, status = result.state, "started"
        else:
            result, prior_fn, tracked = self._track(lik, frame.index)
            status = "tracking"
        timings["search"] = time.perf_counter() - t1
        size = (frame.intrinsics.width, frame.intrinsics.height)
        assoc = self._associate(lik, detections, result, prior_fn, timings, size)
        out = self._judge(frame, pre, lik, result, assoc, tracked, prior_fn, status, detections, timings,
                          reduction)  # fmt: skip
        timings["total"] = time.perf_counter() - t0 + sum(obs.timings.values())
        return out

    def _judge(self, frame: Frame, pre: Preprocessed, lik: DepthLikelihood, result: SearchResult,
               assoc: Association, tracked: np.ndarray, prior_fn: Objective | None, status: str,
               detections: list[Detection], timings: dict[str, float], reduction: int) -> FrameResult:
        """The last stage: the best pose's likelihood apart from its prior, its residual, whether
        it is lost, the velocity carried into the next frame, and the frame's result."""
        t2 = time.perf_counter()
        best = assoc.state
        skin = self.model.skin_matrices(best[None])
        # The search already scored the best pose: split its objective instead of rendering again.
        lp = float(prior_fn(best[None])[0]) if prior_fn is not None else 0.0
        loglik = assoc.score - lp
        err = -loglik * self.params.likelihood.scale_m
        mean_err = lik.mean_pixel_error(err)
        rendered, residual = lik.residual(skin[0])
        vertices = skin_vertices(self.model.tracking_mesh, skin)[0].astype(np.float32)
        unexplained = unexplained_fraction(residual, self.params.likelihood.truncation_m)
        if self.state is not None:
            self.velocity = wrap_yaw(best - self.state)
            # A limb a restart, the recovery or a detection put elsewhere was found, not followed:
            # its jump is no motion to carry on into the next frame, where it would fling it on.
            self.velocity[np.abs(wrap_yaw(best - tracked)) > 1e-6] = 0.0
        self.state = best
        if unexplained > self._lost_fraction:
            self.lost_count += 1
            # A start that does not explain the view is no lock: start afresh on the next frame
            # rather than track a wrong pose for lost_frames (a bad first segmentation).
            if status == "started" or self.lost_count >= self.params.init.lost_frames:
                self.reset()
            status = "lost"
        else:
            self.lost_count = 0
        world = self.model.world_transforms(best[None])[0]
        hyp, scores = result.best_tried(self.params.search.keep_best)
        confidence = joint_confidence(self.model.tracking_mesh, vertices, rendered, residual,
                                      frame.intrinsics, assoc.outcomes, status == "lost")
        estimate = Estimate(
            index=frame.index, time=frame.time, status=status, state=best.copy(),
            joints=self.model.joints(best[None], world[None])[0], joint_confidence=confidence,
            body_shape=self.model.shape, log_likelihood=loglik, log_prior=lp, part_transforms=world,
        )  # fmt: skip
        hypotheses = Hypotheses(hyp, scores, self.model.joints(hyp))
        timings["finish"] = time.perf_counter() - t2
        return FrameResult(estimate, Diagnostics(
            hypotheses=hypotheses, n_hypotheses=result.hypotheses + assoc.hypotheses,
            pass_scores=result.pass_scores, detections=detections, outcomes=assoc.outcomes,
            rendered=rendered, residual=residual, vertices=vertices, mean_pixel_error=mean_err,
            unexplained=unexplained, preprocessed=pre, timings=timings,
            solver_iterations=self._iterations,
            solver_residual_m=float("nan") if self._solver_view is None else self._solver().data_rms_m(best),
            reduction=reduction,
        ))  # fmt: skip

    # --- parts ------------------------------------------------------------------------

    def _track(self, lik: DepthLikelihood, index: int) -> tuple[SearchResult, Objective, np.ndarray]:
        """The search of a tracked frame: predict with the constant-velocity prior, climb from the
        prediction (the frame's own search parameters), then climb a limb again from its canonical
        poses every `search.restart_every` frames, and recover limbs that leave a patch of the
        subject unexplained. Returns the result, the prior it was scored with, and the climb's own
        state (what the velocity follows)."""
        prev, vel = self.state, self.velocity
        assert prev is not None
        dyn = self.params.dynamics

        prior_fn = MotionPrior(prev, vel, dyn)
        predicted = predict(prev, vel, dyn)
        if self._icp:
            result = self._solve_frame(lik, prev, predicted, prior_fn)
        else:
            result = self._climb(lik, predicted, self.params.search, prior_fn)
        tracked = result.state
        every = self.params.search.restart_every
        if every and index % every == 0:
            limb = (index // every) % len(RESTART_LIBRARY)
            result = self._restart_limbs(lik, result, None, prior_fn, [limb])
        return self._recover(lik, result, prior_fn), prior_fn, tracked

    def _solve_frame(self, lik: DepthLikelihood, prev: np.ndarray, predicted: np.ndarray,
                     prior_fn: MotionPrior) -> SearchResult:
        """The solver's search of a tracked frame: solved from the prediction and (with
        `solver.from_last_pose`) from the last pose; those and the prediction and the last pose as
        they are (so that a solve that made things worse is not kept) rendered in one batch and
        judged by log-likelihood plus prior."""
        sp = self.params.solver
        starts = [predicted, prev] if sp.from_last_pose else [predicted]
        solved = [self._solve(lik, s, prior_fn, None, sp.iterations, gaussian=prior_fn.gaussian,
                              render=False) for s in starts]  # fmt: skip
        states = np.stack([r.state for r in solved] + [predicted, prev])
        scores = lik.log_likelihood(self.model.skin_matrices(states)) + prior_fn(states)
        k = int(np.argmax(scores))
        cost = solved[k].cost if k < len(solved) else float("nan")
        return SearchResult(states[k], float(scores[k]), [float(v) for v in scores], len(states),
                            [states], [np.asarray(scores, np.float64)], cost)  # fmt: skip

    def _local(self, passes: int, scale: float = 1.0, limb_poses: bool = False,
               end_moves: bool = True) -> SearchParams:
        """The search parameters of a climb other than the frame's own (the start's, a limb's from
        a canonical pose, the body fit's, a detection's): its own passes, grids `scale` times as
        wide, `search.local_budget` times the hypotheses; the hands' and feet's moves only with
        `end_moves`."""
        s = self.params.search
        return replace(s, max_passes=passes, coarse_rot_rad=s.coarse_rot_rad * scale,
                       coarse_trans_m=s.coarse_trans_m * scale,
                       max_hypotheses=int(s.max_hypotheses * s.local_budget), limb_poses=limb_poses,
                       end_reach_m=s.end_reach_m if end_moves else 0.0)  # fmt: skip

    def _associate(self, lik: DepthLikelihood, detections: list[Detection], result: SearchResult,
                   prior_fn: Objective | None, timings: dict[str, float],
                   image_size: tuple[int, int], evidence: EvidenceParams | None = None) -> Association:
        """Prune, expand and test the detections against the climb's best pose (combined tracker);
        with evidence off, the climb's result as it is. `evidence` replaces the tracker's own
        evidence parameters (tracker.bench.association replays variants of them)."""
        ep = self.params.evidence if evidence is None else evidence
        if not (ep.use and detections):
            return Association(result.state, result.score, [], 0)
        t = time.perf_counter()

        def climb(start: np.ndarray, anchor: Anchor, backing: Objective, seen: np.ndarray) -> SearchResult:
            limb = [d for d in chain_dofs(anchor.part) if DOFS[d].part not in TRUNK_PARTS]

            def prior(states: np.ndarray) -> np.ndarray:
                return backing(states) + (prior_fn(states) if prior_fn is not None else 0.0)

            if self._icp:  # the anchor's point pulled to where it was seen, the limb solved
                depth = float(np.linalg.norm(seen))
                target = PointTarget(anchor.part, anchor.rest, seen * (1 + anchor.surface_m / depth),
                                     ep.measurement_m)  # fmt: skip
                return self._solve(lik, start, prior, limb, self.params.solver.proposal_iterations,
                                   (target,), gaussian=_gaussian(prior_fn))  # fmt: skip
            return self._climb(lik, start, self._local(ep.climb_passes), prior,
                               steps=search_steps(BODY_CHAIN, limb), trunk_shift_m=ep.trunk_shift_m)

        out = associate(self.model, detections, result.state, result.score, climb, ep, image_size)
        timings["evidence"] = time.perf_counter() - t
        return out

    def _likelihood(self, frame: Frame) -> DepthLikelihood:
        intr = frame.intrinsics
        if self.likelihood is not None and (
            self.likelihood.intrinsics.width * self.params.likelihood.downsample != intr.width
            or self.likelihood.intrinsics.height * self.params.likelihood.downsample != intr.height
        ):
            self.likelihood.close()
            self.likelihood = None
        if self.likelihood is None:
            self.likelihood = DepthLikelihood(
                intr, self.params.likelihood, self.params.renderer, self.params.render_batch,
                min(self.params.render_processes, os.cpu_count() or 1),  # more would only wait
            )
            self.likelihood.set_mesh(self.model.tracking_mesh)
        return self.likelihood

    def _climb(self, lik: DepthLikelihood, start: np.ndarray, search: SearchParams,
               prior_fn: Objective | None = None, steps: list[list[Move]] | None = None,
               trunk_shift_m: float = 0.0) -> SearchResult:
        """Hill-climb log-likelihood (+ prior) from `start` with the grids, passes and budget of
        `search` (the frame's own, or `_local`'s); evidence propagation passes its own steps (one
        limb) and the reach of the root's moves with the limbs held (`trunk_shift_m`,
        tracker.search.end_moves). The moves of hands and feet join the single joints' when
        `search.end_reach_m` allows them.

        With the ICP solver (`search.method` "icp") the same search is the solver's: the whole body
        (the root and trunk first) or the freedoms of `steps`, for as many iterations as the climb
        has passes, the result scored once by rendering."""
        if self._icp:
            dofs = None if steps is None else sorted({m.dof for step in steps for m in step})
            sp = self.params.solver
            if dofs is not None:
                n = sp.proposal_iterations * search.max_passes
            else:
                n = sp.iterations * (1 if search is self.params.search else search.max_passes)
            gaussian, targets = _gaussian(prior_fn), ()
            if gaussian is None and dofs is None:  # the start's and the body fit's: stay near upright
                gaussian = start_prior(start)
                targets = start_targets(self.model, start, self._start_detections, sp.start_target_m)
            return self._solve(lik, start, prior_fn, dofs, n, targets, gaussian=gaussian)
        model = self.model
        climbed = set(range(N_DOF)) if steps is None else {m.dof for step in steps for m in step}

        def moves_of_ends(state: np.ndarray) -> list[list[Move]]:
            moves = []
            if search.end_reach_m:
                moves += end_steps(model, state, climbed, search.end_reach_m / search.coarse_rot_rad)
            if trunk_shift_m:
                moves += held_root_steps(model, state, trunk_shift_m / search.coarse_trans_m)
            return moves

        def objective(states: np.ndarray) -> np.ndarray:
            score = lik.log_likelihood(model.skin_matrices(states))
            return score + prior_fn(states) if prior_fn is not None else score

        base_skin: dict[bytes, np.ndarray] = {}  # the last base's matrices: most steps keep it

        def moving_objective(states: np.ndarray, base: np.ndarray, parts: frozenset[int]) -> np.ndarray:
            key = base.tobytes()
            if key not in base_skin:
                base_skin.clear()
                base_skin[key] = model.skin_matrices(base[None])[0]
            score = lik.log_likelihood(model.skin_matrices(states), base=base_skin[key], moving=parts)
            return score + prior_fn(states) if prior_fn is not None else score

        return hill_climb(
            objective, start, BODY_CHAIN, search, limb_library=LIMB_LIBRARY, steps=steps,
            moving_objective=moving_objective if self.params.draw_moving_only else None,
            extra_steps=moves_of_ends if search.end_reach_m or trunk_shift_m else None,
        )

    @property
    def _icp(self) -> bool:
        return self.params.search.method == "icp"

    @property
    def _lost_fraction(self) -> float:
        """Share of pixels unexplained that counts as lost: the solver's own (a gradient solver
        left behind by a jump stays near the subject and leaves less unexplained)."""
        return self.params.solver.lost_fraction if self._icp else self.params.init.lost_fraction

    def _solve(self, lik: DepthLikelihood, start: np.ndarray, prior_fn: Objective | None,
               dofs: list[int] | None, iterations: int, targets: tuple[PointTarget, ...] = (),
               gaussian: Gaussian | None = None, render: bool = True) -> SearchResult:
        """The ICP solver from `start` over `dofs` (None: the root and trunk for
        `solver.trunk_iterations`, then the whole body), scored by rendering: log-likelihood plus
        `prior_fn` (NaN without `render`). `gaussian` is the solver's own prior term (the motion
        prior's, or the start's)."""
        assert self._solver_view is not None, "the solver's frame is set in step()"
        solver = self._solver()
        state, used = np.asarray(start, np.float64), 0
        if dofs is None and self.params.solver.trunk_iterations:
            trunk = solver.solve(state, gaussian, iterations=self.params.solver.trunk_iterations,
                                 free=_TRUNK_FREE, targets=targets)  # fmt: skip
            state, used = trunk.state, trunk.iterations
        free = None if dofs is None else np.isin(np.arange(N_DOF), dofs)
        solved = solver.solve(state, gaussian, iterations=iterations, free=free, targets=targets)
        self._iterations += used + solved.iterations
        if not render:
            return SearchResult(solved.state, float("nan"), [], 0, [], [], solved.cost)
        score = lik.log_likelihood(self.model.skin_matrices(solved.state[None]))
        if prior_fn is not None:
            score = score + prior_fn(solved.state[None])
        return SearchResult(solved.state, float(score[0]), [float(score[0])], 1,
                            [solved.state[None]], [np.asarray(score, np.float64)], solved.cost)

    def _solver(self) -> Solver:
        """The solver of this body on this frame, made once per (body, frame)."""
        if self._solver_cache is None or self._solver_cache.model is not self.model:
            assert self._solver_view is not None
            self._solver_cache = Solver(self.model, self._solver_view, self.params.solver,
                                        self.params.likelihood.scale_m)  # fmt: skip
        return self._solver_cache

    def _start(self, pre: Preprocessed, lik: DepthLikelihood) -> SearchResult:
        """Automatic start: from standing poses at a few headings and a crouch, each with the
        body size its measured height implies, climb; climb the best standing and the crouch
        again (whole-limb poses tried with the trunk in place), then each limb from canonical
        poses spread over where it can be; keep the better and, the first time, fit overall scale
        and limb lengths.

        Its climbs turn single joints only: with the hands' and feet's moves as well, the start on
        `mb_12_03_walk` chose a body 5% smaller, with legs 10% shorter, that fitted its first
        frame by 32 nats better, and the ankles stayed 12-14 cm off for the whole recording
        (P@10cm 0.863, against 0.991).
        """
        limb_poses = self.params.search.limb_poses
        wide = self._local(3, 1.5, limb_poses, end_moves=False)  # from each standing start and a crouch
        narrow = self._local(2, 1.0, limb_poses, end_moves=False)  # the best of them again
        best: SearchResult | None = None
        best_model = self.model
        for crouching, yaws in ((False, (-30.0, 0.0, 30.0)), (True, (0.0,))):
            if self._fit_shape:
                self._set_shape(BodyShape.for_height(height_scale(pre, crouching) * BodyShape().height), lik)
            posture = max((self._climb(lik, start, wide)
                           for start in root_candidates(pre, self.model, yaws, crouching)),
                          key=lambda r: r.score)  # fmt: skip
            # Standing and crouching are told apart only once each is finished: a crouch with the
            # arms out scores below a small standing body until its limbs are climbed again.
            again = self._climb(lik, posture.state, narrow)
            posture = again if again.score > posture.score else posture
            keep = self.params.init.limb_restarts
            if self._icp:  # the solver reaches from fewer of them: the best by rendering
                keep = min(keep, self.params.solver.start_limb_poses)
            posture = self._restart_limbs(lik, posture, keep, end_moves=False)
            if best is None or posture.score > best.score:
                best, best_model = posture, self.model
        assert best is not None
        if best_model is not self.model:
            self.model = best_model
            lik.set_mesh(self.model.tracking_mesh)
        if self._fit_shape:
            best = self._fit_body(lik, best)
            # Keep the fitted body only once a start explains the view; a failed start (a bad
            # segmentation, someone crouching) must not fix the body's size for good.
            _, residual = lik.residual(self.model.skin_matrices(best.state[None])[0])
            unexplained = unexplained_fraction(residual, self.params.likelihood.truncation_m)
            self._fit_shape = unexplained > self._lost_fraction
        return best

    def _restart_limbs(self, lik: DepthLikelihood, best: SearchResult, keep: int | None,
                       prior_fn: Objective | None = None, limbs: list[int] | None = None,
                       end_moves: bool = True) -> SearchResult:
        """Climb each limb (or those of `limbs`, indices into RESTART_LIBRARY) from its `keep`
        best canonical poses (None: all), as `_climb_limb_poses` does.

        One climb from the whole body's best start leaves a limb where the first moves took it:
        an arm raised overhead, or bent in front of the chest, is far from the standing starts.
        A canonical pose near it often scores badly until climbed (a thin limb a little off
        costs twice), so ranking them unclimbed finds it only when `keep` is most of them.
        """
        if keep == 0:
            return best
        for k in range(len(RESTART_LIBRARY)) if limbs is None else limbs:
            dofs, poses = RESTART_LIBRARY[k]
            if keep is not None and keep < len(poses):  # rank them; all climbed need no ranking
                cands = with_limb_poses(best.state, dofs, poses)
                base = self.model.skin_matrices(best.state[None])[0]
                scores = lik.log_likelihood(self.model.skin_matrices(cands), base=base,
                                            moving=self._limb_parts(k))  # fmt: skip
                if prior_fn is not None:
                    scores = scores + prior_fn(cands)
                poses = poses[np.argsort(-scores)[:keep]]
            best = self._climb_limb_poses(lik, best, k, dofs, poses, prior_fn, end_moves)
        return best

    def _recover(self, lik: DepthLikelihood, best: SearchResult, prior_fn: Objective) -> SearchResult:
        """Where the climbed pose leaves a patch of the subject unexplained, climb the limbs
        again from the canonical poses that pass through it (see tracker.search.recovery). The patch is
        found at the likelihood's resolution (`likelihood.downsample`), `recover_px` counted at
        the sensor's."""
        sp = self.params.search
        if not sp.recover_px:
            return best
        _, residual = lik.residual(self.model.skin_matrices(best.state[None])[0])
        k = self.params.likelihood.downsample
        patch = unexplained_patch(residual, lik.subject, self.params.likelihood.truncation_m,
                                  max(1, sp.recover_px // (k * k)))  # fmt: skip
        if patch is None:
            return best
        if self._grids is None or self._grids[0] is not self.model:
            self._grids = (self.model, limb_grids(self.model))
        for limb, dofs, poses in recovery_candidates(self.model, self._grids[1], best.state, patch,
                                                     lik.subject, lik.intrinsics,
                                                     sp.recover_poses):  # fmt: skip
            best = self._climb_limb_poses(lik, best, limb, dofs, poses, prior_fn)
        return best

    @staticmethod
    def _limb_parts(k: int) -> frozenset[int]:
        """Parts moved by limb k of RESTART_LIBRARY, from its clavicle or hip outward."""
        root = DOFS[RESTART_LIBRARY[k][0][0]].part
        while PARENTS[root] not in TRUNK_PARTS:  # the clavicle moves the arm too
            root = PARENTS[root]
        return descendants(root)

    def _climb_limb_poses(self, lik: DepthLikelihood, best: SearchResult, k: int, dofs: list[int],
                          poses: np.ndarray, prior_fn: Objective | None,
                          end_moves: bool = True) -> SearchResult:  # fmt: skip
        """Climb limb k (of RESTART_LIBRARY) one pass from each of `poses` (values of `dofs`),
        the rest of the body held; the best two more passes; kept if it beats `best`."""
        parts = self._limb_parts(k)
        limb = [d for d, dof in enumerate(DOFS) if dof.part in parts]
        cands = with_limb_poses(best.state, dofs, poses)
        if self._icp:
            return self._solve_limb_poses(lik, best, limb, cands, prior_fn)
        steps = search_steps(BODY_CHAIN, limb)
        one, two = self._local(1, end_moves=end_moves), self._local(2, end_moves=end_moves)
        climbed = [self._climb(lik, c, one, prior_fn, steps=steps) for c in cands]
        top = max(climbed, key=lambda r: r.score)
        spent = best.hypotheses + sum(r.hypotheses for r in climbed)
        if top.score <= best.score:
            return replace(best, hypotheses=spent)
        again = self._climb(lik, top.state, two, prior_fn, steps=steps)
        won = again if again.score > top.score else top
        # The frame's climb as it was, one more entry for what this gained, and every pose tried.
        return SearchResult(won.state, won.score, [*best.pass_scores, won.score],
                            spent + again.hypotheses, best.tried_states + won.tried_states,
                            best.tried_scores + won.tried_scores)  # fmt: skip

    def _solve_limb_poses(self, lik: DepthLikelihood, best: SearchResult, limb: list[int],
                          cands: np.ndarray, prior_fn: Objective | None) -> SearchResult:
        """The solver's `_climb_limb_poses`: the limb solved from each candidate; the one the
        solver's own objective likes best, solved again and rendered, is kept if it renders better
        than `best`. (With the solved candidates ranked by rendering instead, the start kept raised
        arms down: the rendering prefers a limb hidden behind the body to one a little off, the
        solver's points do not; the start's mean error over the eleven benchmark clips 72 mm
        against 55 mm.)"""
        gaussian = _gaussian(prior_fn)
        n = self.params.solver.proposal_iterations
        solved = [self._solve(lik, c, prior_fn, limb, n, gaussian=gaussian, render=False) for c in cands]
        top = min(solved, key=lambda r: r.cost)
        won = self._solve(lik, top.state, prior_fn, limb, n, gaussian=gaussian)
        if not won.score > best.score:
            return replace(best, hypotheses=best.hypotheses + won.hypotheses)
        return SearchResult(won.state, won.score, [*best.pass_scores, won.score],
                            best.hypotheses + won.hypotheses, best.tried_states + won.tried_states,
                            best.tried_scores + won.tried_scores, won.cost)  # fmt: skip

    def _fit_body(self, lik: DepthLikelihood, best: SearchResult) -> SearchResult:
        """Try nearby overall scales, then arm and leg lengths; keep whatever fits best. Only one
        step each way: a pose still wrong at the start favours a smaller body, which would
        otherwise shrink without end.

        The solver's fit is judged by its own objective, each trial against the body it would
        replace solved from the same pose for as long, and the overall size steps on while it
        helps (`solver.fit_scale_steps`): judged by rendering, every re-solved trial lost to
        the start's best pose, which many candidates had competed for, and the body stayed the
        size the measured height gave (10% short on the benchmark's subject, ankles 13 cm off).
        Arms and legs take one step each way: from a start with an arm wrong, more steps made
        it 17% long."""
        fit = self._local(2, 0.5, self.params.search.limb_poses, end_moves=False)
        for kind, factor in _FIT_TRIALS:
            steps = self.params.solver.fit_scale_steps if self._icp and kind == "scale" else 1
            for _ in range(steps):  # on while it helps
                previous_model = self.model
                ref = self._climb(lik, best.state, fit) if self._icp else best
                self._set_shape(_fit_shape(self.model.shape, kind, factor), lik)
                r = self._climb(lik, best.state, fit)
                if not ((r.cost < ref.cost) if self._icp else (r.score > best.score)):
                    self.model = previous_model
                    lik.set_mesh(self.model.tracking_mesh)
                    break
                best = r
        return best

    def _set_shape(self, shape: BodyShape, lik: DepthLikelihood) -> None:
        self.model = BodyModel(shape, self.params.likelihood.mesh_faces)
        lik.set_mesh(self.model.tracking_mesh)

    def _empty(self, frame: Frame, pre: Preprocessed, timings: dict[str, float],
               reduction: int) -> FrameResult:
        timings["total"] = sum(timings.values())
        estimate = Estimate(
            index=frame.index, time=frame.time, status="no_subject", state=np.full(N_DOF, np.nan),
            joints=np.full((16, 3), np.nan), joint_confidence=np.zeros(16), body_shape=self.model.shape,
            log_likelihood=float("nan"), log_prior=float("nan"), part_transforms=None,
        )  # fmt: skip
        return FrameResult(estimate, Diagnostics(
            hypotheses=NO_HYPOTHESES, n_hypotheses=0, pass_scores=[], detections=[], outcomes=[],
            rendered=None, residual=None, vertices=None, mean_pixel_error=float("nan"),
            unexplained=float("nan"), preprocessed=pre, timings=timings, reduction=reduction,
        ))  # fmt: skip
