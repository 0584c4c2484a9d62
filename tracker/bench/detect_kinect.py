"""Head, hand and foot detections on real Kinect v1 depth against Kinect's own joints
(`python -m tracker.bench detect-kinect`).

Every `every`-th frame of each UTD-MHAD sequence (tracker.io.formats.utd_mhad) is seen as the
tracker sees it: reduced to the working resolution (`reduction_factor(width,
TrackerParams().work_width)`, 320x240 -> 160x120), preprocessed with the previous frame's result
chained (every frame is preprocessed, so the chain is the tracker's), then `detect_frame`. The
detections are scored against the Kinect SDK's head joint, its two hand joints and its two foot
joints (`read_kinect_skeleton`; feet are reported, the issue's bar is on heads and hands):

- recall: the share of Kinect's joints of a label with a detection of that label within
  `RADIUS_M`;
- precision: the share of detections of a label within `RADIUS_M` of a Kinect joint of that
  label (two detections on one hand both count as right).

A detection is a point on the surface the camera sees, a joint a point inside the body; how a
joint is read as the place a detection should be (`Reading`) is stated with every figure:

- "surface" (the bar's reading): each Kinect joint moved towards the camera by the surface
  offset the tracker gives the label's anchors (tracker.evidence.propagate: `Anchor.surface_m`,
  `towards_camera`; head 5 cm, hand and foot 3 cm). Nothing else is moved: the distance is to
  Kinect's head and hand joints as the issue states it.
- "anchor": where the tracker itself takes a detection to lie on the body posed as Kinect's
  skeleton: the head's point 8 cm beyond the head joint, away from the shoulder centre; a hand
  anywhere on its wrist-to-fingertip span (18 cm from Kinect's wrist through its hand joint);
  the foot at Kinect's foot joint; each then moved by the surface offset. A difference of
  definition (a head detection is the top of the head, Kinect's head joint its centre) then no
  longer counts as an error.
- "joint": Kinect's joints as they are.

Kinect's skeleton stream runs 1-2 frames ahead of the depth images in UTD-MHAD (judged without
the detector by tracker.io.formats.utd_mhad's `skeleton_lag`: the arm joints of skeleton frame
i - 2 fall on the person at its depth in depth frame i 88% of the time, those of frame i 77%);
fast hands are then 10-20 cm from where the depth shows them. So depth frame i is compared with
skeleton frame i - lag, each sequence's lag found that way unless `--skeleton-lag` fixes it.

Two sets of detections are scored: all that `detect_frame` returns (each past the classifier's
own per-label `min_score` in detector.json) and those the tracker uses, scoring at least
`EvidenceParams().min_score`. Kinect's skeleton is an estimate, not ground truth, so these are
agreement figures.
"""

from __future__ import annotations

import json
import textwrap
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tracker.bench.kinect import sequences
from tracker.bench.report import DocsTarget
from tracker.evidence.propagate import anchors, towards_camera
from tracker.io.formats.utd_mhad import (
    CX,
    CY,
    FOCAL_PX,
    FPS,
    HEIGHT,
    KINECT_JOINTS,
    WIDTH,
    read_depth,
    read_kinect_skeleton,
    skeleton_lag,
    skeleton_path,
)
from tracker.io.recording import Frame, Intrinsics
from tracker.model.body import BodyModel
from tracker.observe.detect import LABELS, Detection, Detector, agex, detect_frame, load_detector
from tracker.observe.preprocess import preprocess
from tracker.observe.reduce import reduced_frame, reduction_factor
from tracker.params import TrackerParams

RADIUS_M = 0.10
BAR = {"head": (0.8, 0.9), "hand": (0.8, 0.9)}
"""The issue's bar per label: (recall, precision), in the "surface" reading."""
COUNTS = ("joints", "found", "detections", "right")
SETS = ("tracked", "all")

ScoredFrame = tuple[list[Detection], np.ndarray]
"""One frame's detections and Kinect's (20, 3) joints (KINECT_JOINTS order, camera frame, NaN
where Kinect gave none)."""


@dataclass(frozen=True)
class Reading:
    """How Kinect's joints are read as the place a detection should be.

    surface_m: per label, how far the place is moved towards the camera; head_beyond_m: the
    head's place this far beyond Kinect's head joint, away from its shoulder centre; hand_span_m:
    a hand's place is the segment from Kinect's wrist this far through its hand joint (0: the
    hand joint itself)."""

    surface_m: dict[str, float]
    head_beyond_m: float = 0.0
    hand_span_m: float = 0.0


def readings() -> dict[str, Reading]:
    """The three readings of the module docstring, their lengths taken from the tracker's anchors
    on the default body."""
    model = BodyModel()
    by_label = anchors(model)
    surface = {label: group[0].surface_m for label, group in by_label.items()}
    beyond = float(np.linalg.norm(by_label["head"][0].rest - model.skeleton.landmarks["head"][1]))
    span = by_label["hand"][0].span
    assert span is not None  # a hand's anchor always has its span
    return {"surface": Reading(surface),
            "anchor": Reading(surface, beyond, float(np.linalg.norm(span[1] - span[0]))),
            "joint": Reading(dict.fromkeys(LABELS, 0.0))}  # fmt: skip


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def references(kinect: np.ndarray, reading: Reading) -> dict[str, np.ndarray]:
    """One frame's (20, 3) Kinect joints -> per label (k, 2, 3) segments (start, end; a point is
    a segment of no length) where its detections should lie; NaN where Kinect lacks a joint."""
    j = {name: np.asarray(kinect[i], np.float64) for i, name in enumerate(KINECT_JOINTS)}
    head = j["head"]
    if reading.head_beyond_m:
        head = head + reading.head_beyond_m * _unit(head - j["shoulder_center"])
    hands = []
    for side in ("left", "right"):
        wrist, hand = j[f"{side}_wrist"], j[f"{side}_hand"]
        hands.append((wrist, wrist + reading.hand_span_m * _unit(hand - wrist)) if reading.hand_span_m
                     else (hand, hand))  # fmt: skip
    places = {"head": [(head, head)], "hand": hands, "foot": [(j["left_foot"],) * 2, (j["right_foot"],) * 2]}
    return {label: towards_camera(np.array(v), reading.surface_m[label]) for label, v in places.items()}


def _nearest(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(m, 3) points, (k, 2, 3) segments -> (k, m, 3) point minus its nearest point on each segment."""
    a = segments[:, None, 0]
    ab = segments[:, None, 1] - a
    t = np.clip(np.sum((points[None] - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0, 1)
    return points[None] - (a + t[..., None] * ab)


def _known(segments: np.ndarray) -> np.ndarray:
    return segments[np.isfinite(segments).all(axis=(1, 2))]


def frame_counts(detections: Sequence[Detection], places: dict[str, np.ndarray], radius_m: float = RADIUS_M,
                 min_score: float = 0.0) -> dict[str, np.ndarray]:
    """Per label, (joints, found, detections, right) of one frame: Kinect's joints with a place
    (`references`), those with a detection of the label within `radius_m` of their place,
    detections scoring at least `min_score`, those within `radius_m` of a place of their label."""
    out = {}
    for label in LABELS:
        segments = _known(places[label])
        found = np.array([d.position for d in detections if d.label == label and d.score >= min_score],
                         np.float64).reshape(-1, 3)  # fmt: skip
        near = np.linalg.norm(_nearest(found, segments), axis=-1) <= radius_m
        out[label] = np.array([len(segments), near.any(axis=1).sum(), len(found), near.any(axis=0).sum()])
    return out


def scores(frames: Iterable[ScoredFrame], reading: Reading, radius_m: float = RADIUS_M,
           min_score: float = 0.0) -> dict[str, dict[str, float]]:
    """Per label, the counts of `frame_counts` summed over `frames`, with recall (found / joints)
    and precision (right / detections), NaN where there is nothing to divide by."""
    total = {label: np.zeros(len(COUNTS), int) for label in LABELS}
    for detections, kinect in frames:
        counts = frame_counts(detections, references(kinect, reading), radius_m, min_score)
        for label in LABELS:
            total[label] += counts[label]
    return {label: _rates(dict(zip(COUNTS, (int(v) for v in c), strict=True))) for label, c in total.items()}


def median_offsets(frames: Iterable[ScoredFrame], reading: Reading,
                   min_score: float = 0.0) -> dict[str, list[float] | None]:
    """Per label, the median of (detection - the nearest place of its label) over every
    detection scoring at least `min_score` in a frame with such a place (m, camera axes; None
    without any): a difference of definition shows as an offset that stays."""
    found: dict[str, list[np.ndarray]] = {label: [] for label in LABELS}
    for detections, kinect in frames:
        places = references(kinect, reading)
        for d in detections:
            segments = _known(places[d.label])
            if d.score < min_score or not len(segments):
                continue
            delta = _nearest(np.array([d.position], np.float64), segments)[:, 0]
            found[d.label].append(delta[np.argmin(np.linalg.norm(delta, axis=1))])
    return {label: np.median(v, axis=0).tolist() if v else None for label, v in found.items()}


def _rates(counts: dict) -> dict:
    """Counts -> counts with recall and precision."""
    recall = counts["found"] / counts["joints"] if counts["joints"] else float("nan")
    precision = counts["right"] / counts["detections"] if counts["detections"] else float("nan")
    return {**counts, "recall": recall, "precision": precision}


def _pooled(rows: list[dict], reading: str, key: str | None) -> dict:
    """Counts of every row's scores in `reading` for detection set `key` (None: of the extrema)
    summed, with their rates."""
    got = [r["scores"][reading][key] if key else r["extrema"][reading] for r in rows]
    return {label: _rates({c: sum(g[label][c] for g in got) for c in COUNTS}) for label in LABELS}


@dataclass(frozen=True)
class SequenceRun:
    """One sequence's scored frames. frames: detections with the Kinect joints of their moment;
    candidates: the same frames with every geodesic extremum as a detection of every label (their
    recall is the most a classifier of these extrema could reach); lag: skeleton frame i - lag
    goes with depth frame i; detect_s: mean seconds per detection."""

    frames: list[ScoredFrame]
    candidates: list[ScoredFrame]
    n_frames: int
    lag: int
    detect_s: float


def sequence_frames(depth_path: Path, every: int, model: Detector | None, params: TrackerParams,
                    lag: int | None = None) -> SequenceRun:
    """Detections and Kinect joints of every `every`-th frame of one sequence, the frames seen as
    the tracker sees them, with skeleton frame i - lag (`lag` None: `skeleton_lag`'s)."""
    model = model or load_detector()
    depth = read_depth(depth_path)
    skeleton = skeleton_path(depth_path)
    if skeleton is None:
        raise FileNotFoundError(f"no Kinect skeleton beside {depth_path}")
    joints = read_kinect_skeleton(skeleton, len(depth))
    k = Intrinsics(FOCAL_PX, FOCAL_PX, CX, CY, WIDTH, HEIGHT)
    lag = skeleton_lag(depth, joints, k) if lag is None else lag
    factor = reduction_factor(k.width, params.work_width)
    out: list[ScoredFrame] = []
    candidates: list[ScoredFrame] = []
    previous, seconds = None, 0.0
    for i in range(len(depth)):
        frame = reduced_frame(Frame(i, depth[i].astype(np.float32) * np.float32(0.001), k, i / FPS), factor)
        previous = preprocess(frame, params.preprocess, previous)
        if i % every or i < lag:
            continue
        started = time.perf_counter()
        detections = detect_frame(frame, previous, model)
        seconds += time.perf_counter() - started
        out.append((detections, joints[i - lag]))
        found = agex(previous.subject_depth, frame.intrinsics, model.agex_params, previous.floor_plane)
        candidates.append(([Detection(label, tuple(float(v) for v in e.position), 1.0, e.pixel,
                                      e.orientation, e.geodesic_m)
                            for e in found.extrema for label in LABELS], joints[i - lag]))  # fmt: skip
    return SequenceRun(out, candidates, len(depth), lag, seconds / max(len(out), 1))


def run_detect_kinect_bench(folder: Path, out_dir: Path, every: int = 3, names: list[str] | None = None,
                            model_path: Path | None = None, docs: DocsTarget | None = None,
                            lag: int | None = None) -> dict:
    """The detector on each sequence's every `every`-th frame; per-sequence and pooled scores in
    each reading, for all detections and those at the tracker's min_score; the skeleton `lag`
    frames behind (None: each sequence's `skeleton_lag`)."""
    paths = sequences(folder, names)
    if not paths:
        raise FileNotFoundError(f"no UTD-MHAD *_depth.mat files under {folder / 'Depth'}")
    model = Detector.load(model_path) if model_path is not None else None
    params = TrackerParams()
    cut = {"tracked": params.evidence.min_score, "all": 0.0}
    ways = readings()
    rows, everything, started = [], [], time.perf_counter()
    for path in paths:
        run = sequence_frames(path, every, model, params, lag)
        frames, candidates = run.frames, run.candidates
        everything += frames
        row = {"sequence": path.stem.removesuffix("_depth"), "frames": run.n_frames, "scored": len(frames),
               "lag": run.lag, "detect_ms": 1000.0 * run.detect_s,
               "scores": {name: {key: scores(frames, reading, min_score=cut[key]) for key in SETS}
                          for name, reading in ways.items()},
               "extrema": {name: scores(candidates, reading) for name, reading in ways.items()}}  # fmt: skip
        rows.append(row)
        tracked = row["scores"]["surface"]["tracked"]
        print(f"{row['sequence']:<10} {len(frames):3d} frames, lag {run.lag}  " + "  ".join(
            f"{label} R {tracked[label]['recall']:.2f} P {tracked[label]['precision']:.2f}"
            for label in LABELS) + f"  ({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
    out = {"every": every, "radius_m": RADIUS_M, "min_score": cut["tracked"], "lag": lag,
           "readings": {name: vars(r) for name, r in ways.items()},
           "model": str(model_path) if model_path is not None else "tracker/observe/models/detector.yml.gz",
           "work_width": params.work_width, "rows": rows,
           "overall": {name: {key: _pooled(rows, name, key) for key in SETS} for name in ways},
           "extrema": {name: _pooled(rows, name, None) for name in ways},
           "offset_m": {name: median_offsets(everything, r, cut["tracked"]) for name, r in ways.items()}}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "detect_kinect.json").write_text(json.dumps(out, indent=2))
    if docs is not None:
        docs.write("detect-kinect", markdown(out))
    return out


def _cell(s: dict) -> str:
    return f"{s['recall']:.2f} / {s['precision']:.2f}"


def _mm(offset: list[float] | None) -> str:
    return "none" if offset is None else "(" + ", ".join(f"{1000 * c:.0f}" for c in offset) + ")"


def _pooled_cells(total: dict) -> str:
    return " | ".join(f"{total[label]['recall']:.3f} | {total[label]['precision']:.3f} | "
                      f"{total[label]['detections']} / {total[label]['joints']}" for label in LABELS)


def markdown(out: dict) -> str:
    """The pooled table (each reading, both detection sets), each reading's median offsets and
    the per-sequence recall / precision."""
    offsets = out["readings"]["surface"]["surface_m"]
    surface = ", ".join(f"{label} {100 * v:.0f} cm" for label, v in offsets.items())
    anchor = out["readings"]["anchor"]
    radius = f"{100 * out['radius_m']:.0f} cm"
    bar = "; ".join(f"{label} recall >= {r}, precision >= {p}" for label, (r, p) in BAR.items())
    text = (
        f"Detections (`detect_frame`, model `{out['model']}`) on real Kinect v1 sequences of UTD-MHAD "
        f"subject 1, one frame in {out['every']}, reduced to the working resolution (work_width "
        f"{out['work_width']}) and preprocessed as the tracker does, against the Kinect SDK's head, hand "
        "and foot joints (its estimate, not ground truth). Recall: Kinect's joints with a detection of "
        f"their label within {radius} of the joint's place; precision: detections within {radius} of a "
        "place of their label. The place, by reading: \"surface\", the joint moved towards the camera "
        f"by the tracker's surface offset ({surface}); \"anchor\", where the tracker takes a detection "
        f"to lie on the body posed as Kinect's: the head {100 * anchor['head_beyond_m']:.0f} cm beyond "
        "Kinect's head joint (away from its shoulder centre), a hand anywhere on the "
        f"{100 * anchor['hand_span_m']:.0f} cm from its wrist through its hand joint, the foot at its "
        "foot joint, each moved by the surface offset; \"joint\", the joint as it is. \"all\": every "
        f"detection; \"tracked\": those scoring at least min_score {out['min_score']} (what the tracker "
        f"uses). The bar, in the surface reading: {bar}. Kinect's skeleton runs ahead of the depth "
        "images: depth frame i is compared with skeleton frame i - lag, "
        + ("the lag each sequence's arm joints agree best with its depth at (`skeleton_lag`, in the "
           "table)." if out["lag"] is None else f"lag {out['lag']} in every sequence.")
    )
    lines = [
        *textwrap.wrap(text, 100),
        "",
        "| reading | detections | " + " | ".join(
            f"{label} recall | {label} precision | {label} detections / joints" for label in LABELS) + " |",
        "| --- | --- | " + " | ".join("---: | ---: | ---:" for _ in LABELS) + " |",
    ]  # fmt: skip
    for name, by_set in out["overall"].items():
        lines += [f"| {name} | {key} | {_pooled_cells(by_set[key])} |" for key in SETS]
    frames = sum(r["scored"] for r in out["rows"])
    detect_ms = sum(r["detect_ms"] * r["scored"] for r in out["rows"]) / max(frames, 1)
    lines += ["", f"{frames} frames scored; detection {detect_ms:.1f} ms a frame on average. Median offset",
              "of a tracked detection from the nearest place of its label (mm; x right, y down, z away from",
              "the camera):", ""]  # fmt: skip
    lines += [f"- {name}: " + ", ".join(f"{label} {_mm(v)}" for label, v in by_label.items())
              for name, by_label in out["offset_m"].items()]
    lines += ["", "Recall of the geodesic extrema themselves (a place with any extremum within "
              f"{radius}, whatever the", "classifier says: the most a classifier of these extrema could "
              "reach):", ""]
    lines += [f"- {name}: " + ", ".join(f"{label} {by_label[label]['recall']:.3f}" for label in LABELS)
              for name, by_label in out["extrema"].items()]
    lines += ["", "Per sequence, recall / precision of the tracked detections:", "",
              "| sequence | frames | lag | " + " | ".join(f"{label} surface" for label in LABELS) + " | "
              + " | ".join(f"{label} anchor" for label in LABELS) + " |",
              "| --- | ---: | ---: | " + " | ".join(["---:"] * 2 * len(LABELS)) + " |"]  # fmt: skip
    for r in out["rows"]:
        tracked = [r["scores"][name]["tracked"] for name in ("surface", "anchor")]
        cells = [_cell(by_label[label]) for by_label in tracked for label in LABELS]
        lines.append(f"| {r['sequence']} | {r['scored']} | {r['lag']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
