"""The tracker's one parameter tree: typed, documented, with ranges and units.

The command line reads it from JSON, the web app builds its controls from the field metadata,
and every result records it. Adding a parameter is one `param(...)` line in one group.

A name the tree does not know is an error, not ignored: a typo must not leave a setting at its
default unnoticed. A parameter that has been removed is refused the same way, with a sentence
saying why (REMOVED), so an old JSON file fails once, clearly; delete the name from it. Result
files keep their parameters as JSON text that loading does not parse, so old results still load.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tracker.io.npzfile import decode_json
from tracker.observe.preprocess import PreprocessParams


def param(default: Any, lo: float | None = None, hi: float | None = None, unit: str = "",
          help: str = "", choices: tuple[str, ...] | None = None) -> Any:
    """A field with the metadata a GUI needs: range, unit, one line of help, or choices."""
    meta = {"range": (lo, hi), "unit": unit, "help": help, "choices": choices}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class LikelihoodParams:
    """How the rendered body is compared with the measured depth."""

    truncation_m: float = param(0.10, 0.02, 0.5, "m", "largest error one pixel can contribute")
    scale_m: float = param(0.02, 0.005, 0.2, "m", "error per pixel worth one nat of log-likelihood")
    window: int = param(0, 0, 3, "px", "neighbourhood radius a ray may hit instead (smoothing)")
    downsample: int = param(1, 1, 4, "x", "compare on an image this many times smaller")
    surfaces: bool = param(True, help="let what is measured in front hide the body, the floor "
                           "touch it, and unmeasured pixels at the subject's edge cost nothing")
    contact_m: float = param(0.05, 0.005, 0.3, "m", "how near a surface counts as touching it")
    edge_px: int = param(3, 0, 10, "px", "unmeasured pixels this near the subject may hold body")
    mesh_faces: int = param(3000, 500, 12000, "", "triangles of the body mesh rendered per hypothesis")
    crop: bool = param(True, help="score per hypothesis only the pixels a batch can change, "
                       "the rest of the image once (same scores, faster)")


@dataclass(frozen=True)
class DynamicsParams:
    """Constant velocity with Gaussian accelerations."""

    accel_trans_m: float = param(0.04, 0.001, 0.5, "m/frame^2", "std of root acceleration")
    accel_rot_rad: float = param(0.25, 0.01, 2.0, "rad/frame^2", "std of joint angle acceleration")
    velocity_damping: float = param(0.7, 0.0, 1.0, "", "share of last velocity carried forward")


@dataclass(frozen=True)
class SearchParams:
    """The per-frame search: which solver, and the 2010 hill climb's grids (root outward: a coarse
    grid per degree of freedom, then a finer one), which the start and the limb searches also use
    when the climb is chosen."""

    method: str = param("climb", help="per-frame solver: articulated ICP with free space (fast), or the "
                        "2010 grid hill climb", choices=("icp", "climb"))

    coarse_points: int = param(6, 2, 16, "", "grid points of the coarse stage (besides 0)")
    coarse_rot_rad: float = param(0.35, 0.02, 1.5, "rad", "half-width of the coarse angle grid")
    coarse_trans_m: float = param(0.08, 0.005, 0.5, "m", "half-width of the coarse root grid")
    fine_points: int = param(4, 0, 16, "", "grid points of the fine stage (besides 0)")
    fine_fraction: float = param(0.25, 0.05, 0.9, "", "fine half-width as a share of coarse")
    max_passes: int = param(3, 1, 10, "", "passes over the chain per frame")
    pass_shrink: float = param(0.7, 0.2, 1.0, "", "grid width of each pass relative to the last")
    limb_poses: bool = param(True, help="try canonical arm and leg poses before climbing")
    end_reach_m: float = param(0.12, 0.0, 0.5, "m", "half-width of the coarse grid that moves a hand "
                               "or foot (the whole limb at once) along each axis while tracking; 0 = none")
    restart_every: int = param(0, 0, 100, "frames", "every this many frames climb one limb (in turn) "
                               "again from each of its spread canonical poses; 0 = never")
    recover_px: int = param(30, 0, 2000, "px", "climb limbs again from the canonical poses through "
                            "a patch of the subject left unexplained this large; 0 = never")
    recover_poses: int = param(8, 1, 96, "poses", "canonical limb poses climbed per recovery")
    min_gain: float = param(0.5, 0.0, 100.0, "nats", "stop when a pass gains less than this")
    max_hypotheses: int = param(4000, 100, 100000, "", "budget of evaluated poses of the frame's climb")
    local_budget: float = param(4.0, 0.25, 20.0, "x", "budget of each other climb (the start's, a limb's "
                                "from a canonical pose, the body fit's, a detection's) in max_hypotheses")
    keep_best: int = param(48, 1, 512, "", "hypotheses kept in the result for display")


@dataclass(frozen=True)
class EvidenceParams:
    """Detections brought into the pose: prune the explained, propagate the rest with the
    unscented transform, climb, keep a correspondence only if the full objective improves."""

    use: bool = param(True, help="use detections (off: the model-based tracker alone)")
    prune: bool = param(True, help="skip detections the current pose already explains")
    prune_m: float = param(0.1, 0.01, 0.5, "m", "a head or hand detection this near its part is explained")
    prune_foot_m: float = param(0.18, 0.01, 0.5, "m", "the same for feet (toe or heel: less precise)")
    min_gain: float = param(1.0, 0.0, 100.0, "nats", "a correspondence must raise the objective this much")
    support_nats: float = param(40.0, 0.0, 500.0, "nats", "what a detection its part explains adds to "
                                "a state's objective when correspondences are judged (times its score)")
    min_score: float = param(0.5, 0.0, 1.0, "", "ignore detections the classifier scores lower")
    max_candidates: int = param(4, 0, 16, "", "correspondences tried per frame, best first")
    border_px: int = param(2, 0, 20, "px", "ignore detections this near the image border, "
                           "where the view cuts the body rather than a part ending")
    measurement_m: float = param(0.02, 0.002, 0.2, "m", "std of a detection's position")
    prior_root_m: float = param(0.004, 0.0005, 0.2, "m", "how far the root may move for one detection")
    prior_trunk_rad: float = param(0.015, 0.001, 1.0, "rad", "how far the trunk may turn for one")
    prior_limb_rad: float = param(0.5, 0.05, 2.0, "rad", "how far a limb joint may turn for one")
    iterations: int = param(16, 1, 50, "", "relinearisations of the unscented update")
    max_step_rad: float = param(0.3, 0.02, 3.0, "rad", "largest change of a joint per relinearisation")
    sigma_spread: float = param(0.2, 0.01, 1.0, "", "unscented alpha: how far sigma points spread")
    tolerance_rad: float = param(1e-3, 1e-6, 0.1, "rad", "stop relinearising below this change")
    climb_passes: int = param(2, 0, 5, "", "hill-climbing passes over the limb after propagation")
    trunk_shift_m: float = param(0.0, 0.0, 0.3, "m", "half-width of the coarse grid that moves the root "
                                 "with every limb's elbow, knee, wrist and ankle held, in the climb after "
                                 "propagation; 0 = none")


@dataclass(frozen=True)
class SolverParams:
    """The articulated ICP solver (search.method "icp"): damped Gauss-Newton on subject points to
    the body's capsules, free space, the motion prior, joint limits and no interpenetration."""

    iterations: int = param(8, 1, 50, "", "Gauss-Newton iterations over the whole body per solve")
    trunk_iterations: int = param(2, 0, 20, "", "iterations on the root and trunk alone before them")
    points: int = param(1200, 100, 10000, "", "subject points the data term uses (fixed cost per frame)")
    huber_m: float = param(0.02, 0.002, 0.2, "m", "a point's residual beyond this counts linearly")
    free_space: float = param(0.1, 0.0, 10.0, "x", "weight of the free-space term against the data term")
    margin_m: float = param(0.04, 0.0, 0.3, "m", "how far in front of the measured depth the body may be")
    tolerance_m: float = param(0.03, 0.0, 0.3, "m", "how far beside the subject the body may reach")
    sample_spacing_m: float = param(0.04, 0.015, 0.1, "m", "spacing of the body's surface samples")
    unknown_px: int = param(3, 0, 10, "px", "unmeasured pixels this near the subject cost nothing")
    prior_weight: float = param(1.0, 0.0, 100.0, "x", "weight of the motion prior in the solver "
                                "(the judge's is always 1)")
    collision_m: float = param(0.003, 0.0005, 0.05, "m", "overlap of two limbs worth half a nat")
    collision_share: float = param(0.8, 0.3, 1.0, "", "share of two capsules' radii they may overlap to")
    damping: float = param(1e-3, 1e-6, 10.0, "", "Levenberg-Marquardt damping to begin with")
    min_step_rad: float = param(1e-3, 1e-6, 0.1, "rad", "stop when no freedom moves more than this")
    from_last_pose: bool = param(False, help="solve from the last pose as well as from the prediction; "
                                 "the rendering keeps the better")
    start_limb_poses: int = param(12, 0, 32, "poses", "canonical poses per limb solved from at a start, "
                                  "the best by rendering")
    start_target_m: float = param(0.01, 0.002, 0.2, "m", "std of a detection pulling its part at the start")
    fit_scale_steps: int = param(3, 1, 10, "", "5% steps of overall size the start's body fit may take "
                                 "each way, judged by the solver's objective")
    proposal_iterations: int = param(4, 0, 20, "", "iterations on a limb for each detection or "
                                     "recovery candidate")
    lost_fraction: float = param(0.25, 0.05, 1.0, "", "share of pixels unexplained that counts as lost "
                                 "with the solver (the climb's: init.lost_fraction)")


@dataclass(frozen=True)
class InitParams:
    """Automatic start and recovery. Assumes a person standing roughly upright, facing the
    camera within about 45 degrees, or crouching, in the first frames."""

    fit_body: bool = param(True, help="fit overall size and limb lengths at the start")
    limb_restarts: int = param(32, 0, 32, "poses", "canonical poses per limb climbed again at a start")
    lost_fraction: float = param(0.4, 0.05, 1.0, "", "share of pixels unexplained that counts as lost")
    lost_frames: int = param(4, 1, 50, "frames", "lost this many frames in a row: start again")
    min_subject_px: int = param(150, 10, 5000, "px", "fewer subject pixels: nobody in view")


@dataclass(frozen=True)
class TrackerParams:
    """Everything the tracker can be told."""

    preprocess: PreprocessParams = field(default_factory=PreprocessParams)
    likelihood: LikelihoodParams = field(default_factory=LikelihoodParams)
    dynamics: DynamicsParams = field(default_factory=DynamicsParams)
    search: SearchParams = field(default_factory=SearchParams)
    init: InitParams = field(default_factory=InitParams)
    evidence: EvidenceParams = field(default_factory=EvidenceParams)
    solver: SolverParams = field(default_factory=SolverParams)
    work_width: int = param(176, 64, 1280, "px", "frames wider than this are tracked reduced by a whole "
                            "factor (cost fixed whatever the sensor; joints stay in metres)")
    detect: bool = param(True, help="detect head, hands and feet each frame")
    pipelined: bool = param(True, help="observe the next frame (preprocess, detect) in a second process "
                            "while this one is tracked: the same results, sooner")
    renderer: str = param("gl", help="depth renderer backend", choices=("gl", "ref"))
    render_batch: int = param(256, 1, 1024, "", "hypotheses drawn per pass")
    render_processes: int = param(2, 1, 16, "", "GL renderers, one per process, sharing each batch "
                                  "(1 = this process only; at most one per CPU core is used)")
    smoothing: float = param(0.0, 0.0, 1.0, "", "causal smoothing of the output joints (one-euro); 0 = raw")
    draw_moving_only: bool = param(True, help="per hypothesis draw only the parts a search step "
                                   "moves, the rest once per step (same scores, faster)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrackerParams:
        """Parameters from a (possibly partial) dict; unknown names are an error, not ignored."""
        return _build(cls, data, "")

    @classmethod
    def from_json(cls, text: str) -> TrackerParams:
        try:
            data = decode_json(text)
        except ValueError as exc:
            raise ValueError(f"parameters are not valid JSON ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError("parameters must be a JSON object")
        return cls.from_dict(data)

    @classmethod
    def from_file(cls, path: str | Path) -> TrackerParams:
        """Parameters from a JSON file; a file that cannot be read or parsed raises ValueError
        with one sentence naming it."""
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ValueError(f"cannot read parameters {path}: {exc.strerror}") from None
        try:
            return cls.from_json(text)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def replace_path(self, path: str, value: Any) -> TrackerParams:
        """A copy with one value changed, named like "search.max_passes"."""
        data = self.to_dict()
        node = data
        keys = path.split(".")
        for key in keys[:-1]:
            node = node[key]
        if keys[-1] not in node:
            raise KeyError(f"no parameter named {path!r}")
        node[keys[-1]] = value
        return TrackerParams.from_dict(data)


REMOVED: dict[str, str] = {
    "init.fit_frames": "nothing read it: the automatic start fits the body on the frame it starts on",
}
"""Parameters that no longer exist, by path, and why."""


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for name in sorted(set(data) - names):
        if f"{prefix}{name}" in REMOVED:
            raise ValueError(f"parameter {prefix}{name} was removed ({REMOVED[prefix + name]}); "
                             "delete it from the parameters")
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown parameter {prefix}{unknown[0]!r}; known: {', '.join(sorted(names))}")
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        hint, value = hints[f.name], data[f.name]
        where = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ValueError(f"parameter group {where} must be an object")
            values[f.name] = _build(hint, value, where + ".")
            continue
        values[f.name] = _coerce(hint, value, where)
        lo, hi = f.metadata.get("range", (None, None))
        if isinstance(values[f.name], (int, float)) and not isinstance(values[f.name], bool):
            if (lo is not None and values[f.name] < lo) or (hi is not None and values[f.name] > hi):
                raise ValueError(f"parameter {where} = {value} is outside [{lo}, {hi}]")
        choices = f.metadata.get("choices")
        if choices and values[f.name] not in choices:
            raise ValueError(f"parameter {where} must be one of {', '.join(choices)}, got {value!r}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        group = f" in {prefix.rstrip('.')}" if prefix else ""
        raise ValueError(f"invalid parameters{group}: {exc}") from None


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """JSON values to the field's type: ints stay ints, lists become tuples."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"parameter {where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
            raise ValueError(f"parameter {where} must be a whole number, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
            raise ValueError(f"parameter {where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"parameter {where} must be a string, got {value!r}")
        return value
    if origin is tuple or (isinstance(hint, types.GenericAlias) and origin is tuple):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"parameter {where} must be a list, got {value!r}")
        return tuple(float(v) for v in value)
    return value
