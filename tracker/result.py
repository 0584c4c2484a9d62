"""What the tracker made of one frame, and the one way from frames to a result file.

A FrameResult holds the `Estimate` (the pose a frame ends with: what result files, exports and
the evaluator carry) apart from the `Diagnostics` (how the tracker got there: what the debugger
shows besides). `ResultWriter` turns FrameResults into the TrackResult of a result file; the
command line's `track` and the debugger's export both go through it, so their files hold the
same keys and every exporter reads either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracker.evidence.association import DetectionOutcome
from tracker.io.recording import JOINT_NAMES
from tracker.io.results import TrackResult
from tracker.model.shape import BodyShape
from tracker.model.skeleton import N_DOF
from tracker.observe.detect import Detection
from tracker.observe.preprocess import Preprocessed
from tracker.params import TrackerParams
from tracker.smoothing import smooth_joints

STAGES = ("preprocess", "detect", "search", "evidence", "finish")
"""Diagnostics.timings keys a result file keeps per frame, as `seconds_<stage>`."""
JUDGED = ("accepted", "rejected", "pruned")
"""Association outcomes a result file counts per frame, as `detections_<status>`."""


@dataclass(frozen=True, eq=False)
class Estimate:
    """The pose the tracker settled on for one frame; camera frame, metres.

    status: "tracking", "started" (the automatic start ran), "lost" (kept, but the fit is poor)
    or "no_subject" (no estimate: NaN state and joints, no part transforms).
    """

    index: int
    time: float  # seconds, the frame's timestamp
    status: str
    state: np.ndarray  # (D,) pose state
    joints: np.ndarray  # (16, 3) in `joint_names` order, raw (never smoothed)
    joint_confidence: np.ndarray  # (16,) 0..1, see tracker.evidence.confidence
    body_shape: BodyShape  # the body the pose was fitted with
    log_likelihood: float
    log_prior: float
    part_transforms: np.ndarray | None  # (B, 4, 4) world transform per part, for skinning
    joint_names: tuple[str, ...] = JOINT_NAMES


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """The best poses the search tried, best first, posed by the tracker so no reader poses them
    again."""

    states: np.ndarray  # (K, D)
    scores: np.ndarray  # (K,) objective values (log-likelihood + log-prior)
    joints: np.ndarray  # (K, 16, 3)

    def __len__(self) -> int:
        return len(self.states)


NO_HYPOTHESES = Hypotheses(np.zeros((0, N_DOF)), np.zeros(0), np.zeros((0, len(JOINT_NAMES), 3)))


@dataclass(frozen=True, eq=False)
class Diagnostics:
    """How the tracker reached a frame's estimate: what the debugger shows besides the pose.

    Images and detection pixels are at the working resolution (the input reduced `reduction`
    times, see tracker.observe.reduce; the rendered and residual images a further
    `likelihood.downsample` times); images are None without an estimate.
    """

    hypotheses: Hypotheses
    n_hypotheses: int  # poses scored this frame (search and association)
    pass_scores: list[float]  # the objective after each pass of the search
    detections: list[Detection]  # head/hand/foot, best first
    outcomes: list[DetectionOutcome]  # what association made of them (empty with evidence off)
    rendered: np.ndarray | None  # (H, W) the estimate's depth, metres
    residual: np.ndarray | None  # (H, W) see DepthLikelihood.residual
    vertices: np.ndarray | None  # (V, 3) the tracking mesh, skinned to the estimate
    mean_pixel_error: float  # metres per subject pixel
    unexplained: float  # share of body-or-subject pixels off by the truncation or more
    preprocessed: Preprocessed
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage, and "total"
    solver_iterations: int = 0  # the ICP solver's iterations this frame (0 with the hill climb)
    solver_residual_m: float = float("nan")  # its last RMS point-to-body distance
    reduction: int = 1  # the input's pixels per working pixel, along each axis


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Everything the tracker did on one frame: `Tracker.step`'s answer, what the app draws and,
    through ResultWriter, what a result file holds."""

    estimate: Estimate
    diagnostics: Diagnostics

    @property
    def has_estimate(self) -> bool:
        return bool(np.isfinite(self.estimate.state).all())


class ResultWriter:
    """FrameResults -> the TrackResult of a result file (shared/CONTRACT.md section 3 and its extras).

    Frames never added are written as having no estimate, with status "untracked", so a file has
    one row per recording frame. With `params.smoothing` > 0 the file's `joints` are the raw ones
    smoothed causally over `timestamps` and the tracker's own are kept as `joints_raw`.
    """

    def __init__(self, n_frames: int, params: TrackerParams, timestamps: np.ndarray) -> None:
        n = n_frames
        self.params = params
        self.timestamps = np.asarray(timestamps, np.float64)
        self.joints = np.full((n, len(JOINT_NAMES), 3), np.nan, np.float32)
        self.state = np.full((n, N_DOF), np.nan, np.float32)
        self.log_likelihood = np.full(n, np.nan, np.float32)
        self.confidence = np.zeros((n, len(JOINT_NAMES)), np.float32)
        self.seconds = np.zeros(n)
        self.hypotheses = np.zeros(n, np.int32)
        self.solver_iterations = np.zeros(n, np.int16)
        self.solver_residual = np.full(n, np.nan, np.float32)
        self.status = np.full(n, "untracked", dtype="<U10")
        self.stages = {k: np.zeros(n) for k in STAGES}
        self.judged = {k: np.zeros(n, np.int16) for k in JUDGED}
        self._body: tuple[int, BodyShape] | None = None  # the latest frame with an estimate's

    def add(self, result: FrameResult, seconds: float) -> None:
        """Write one frame's row; `seconds` is the wall-clock time the tracker spent on it."""
        e, d = result.estimate, result.diagnostics
        i = e.index
        self.joints[i], self.state[i], self.log_likelihood[i] = e.joints, e.state, e.log_likelihood
        self.confidence[i], self.seconds[i] = e.joint_confidence, seconds
        self.hypotheses[i], self.status[i] = d.n_hypotheses, e.status
        self.solver_iterations[i], self.solver_residual[i] = d.solver_iterations, d.solver_residual_m
        for k in STAGES:
            self.stages[k][i] = d.timings.get(k, 0.0)
        for k in JUDGED:
            self.judged[k][i] = sum(o.status == k for o in d.outcomes)
        if result.has_estimate and (self._body is None or i >= self._body[0]):
            self._body = (i, e.body_shape)

    def finish(self) -> TrackResult:
        """The rows written so far as a TrackResult."""
        # The body the estimates were made with (the automatic start fits it), for exporters that
        # rebuild the skeleton; the default body when the tracker never had an estimate.
        body = (BodyShape() if self._body is None else self._body[1]).to_json()
        joints = self.joints.copy()
        smoothed: dict[str, np.ndarray] = {}
        if self.params.smoothing > 0:
            smoothed = {"joints_raw": joints}
            joints = smooth_joints(joints, self.timestamps, self.params.smoothing).astype(np.float32)
        return TrackResult(
            joints=joints,
            frame_seconds=self.seconds.copy(),
            state=self.state.copy(),
            log_likelihood=self.log_likelihood.copy(),
            params=self.params.to_json(),
            extras={"hypotheses": self.hypotheses.copy(), "status": self.status.copy(),
                    "solver_iterations": self.solver_iterations.copy(),
                    "solver_residual_m": self.solver_residual.copy(),
                    "body_shape": np.array(body), "joint_confidence": self.confidence.copy(), **smoothed,
                    **{f"seconds_{k}": v.copy() for k, v in self.stages.items()},
                    **{f"detections_{k}": v.copy() for k, v in self.judged.items()}},
        )  # fmt: skip
