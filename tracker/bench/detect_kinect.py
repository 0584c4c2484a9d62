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

A detection is a point on the surface the camera sees, a joint a point inside the body. The
tracker reads a detection as the surface `Anchor.surface_m` in front of a point of the part
(tracker.evidence.propagate: `anchors`, `_towards_camera`), so each Kinect joint is moved that
far towards the camera (head 5 cm, hand and foot 3 cm) before the distance is taken; the
figures without that move are reported beside them. Where along the part the anchor lies (8 cm
beyond the head's centre, 12 cm beyond the wrist) is not applied: Kinect's head and hand joints
already stand for the part itself, not for a joint at its root.

Two sets of detections are scored: all that `detect_frame` returns (each past the classifier's
own per-label `min_score` in detector.json) and those the tracker uses, scoring at least
`EvidenceParams().min_score`. Kinect's skeleton is an estimate, not ground truth, so these are
agreement figures.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from tracker.bench.kinect import sequences
from tracker.bench.report import DocsTarget
from tracker.evidence.propagate import _towards_camera, anchors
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
    skeleton_path,
)
from tracker.io.recording import Frame, Intrinsics
from tracker.model.body import BodyModel
from tracker.observe.detect import LABELS, Detection, Detector, detect_frame
from tracker.observe.preprocess import preprocess
from tracker.observe.reduce import reduced_frame, reduction_factor
from tracker.params import TrackerParams

RADIUS_M = 0.10
REFERENCE_JOINTS: dict[str, tuple[str, ...]] = {
    "head": ("head",), "hand": ("left_hand", "right_hand"), "foot": ("left_foot", "right_foot"),
}  # fmt: skip
"""Kinect's joints each label is compared with."""
BAR = {"head": (0.8, 0.9), "hand": (0.8, 0.9)}
"""The issue's bar per label: (recall, precision)."""
COUNTS = ("joints", "found", "detections", "right")

ScoredFrame = tuple[list[Detection], dict[str, np.ndarray]]
"""One frame's detections and, per label, its Kinect joints ((k, 3) camera frame, NaN rows where
Kinect gave none)."""


def surface_offsets() -> dict[str, float]:
    """Per label, how far in front of the part's point the tracker takes a detection to lie (m):
    the `surface_m` of the label's anchors on the default body."""
    return {label: group[0].surface_m for label, group in anchors(BodyModel()).items()}


def frame_counts(detections: Sequence[Detection], reference: dict[str, np.ndarray],
                 surface_m: dict[str, float], radius_m: float = RADIUS_M,
                 min_score: float = 0.0) -> dict[str, np.ndarray]:
    """Per label, (joints, found, detections, right) of one frame: Kinect's joints, those with a
    detection of the label within `radius_m`, detections scoring at least `min_score`, those
    within `radius_m` of one of the label's joints. Each joint is first moved
    `surface_m[label]` towards the camera (0: compared as it is)."""
    out = {}
    for label in LABELS:
        joints = np.asarray(reference[label], np.float64).reshape(-1, 3)
        joints = joints[np.isfinite(joints).all(axis=1)]
        if len(joints):
            joints = _towards_camera(joints, surface_m.get(label, 0.0))
        found = np.array([d.position for d in detections if d.label == label and d.score >= min_score],
                         np.float64).reshape(-1, 3)  # fmt: skip
        near = np.linalg.norm(joints[:, None] - found[None], axis=2) <= radius_m
        out[label] = np.array([len(joints), near.any(axis=1).sum(), len(found), near.any(axis=0).sum()])
    return out


def scores(frames: Iterable[ScoredFrame], surface_m: dict[str, float], radius_m: float = RADIUS_M,
           min_score: float = 0.0) -> dict[str, dict[str, float]]:
    """Per label, the counts of `frame_counts` summed over `frames`, with recall (found / joints)
    and precision (right / detections), NaN where there is nothing to divide by."""
    total = {label: np.zeros(len(COUNTS), int) for label in LABELS}
    for detections, reference in frames:
        for label, counts in frame_counts(detections, reference, surface_m, radius_m, min_score).items():
            total[label] += counts
    return {label: _rates(dict(zip(COUNTS, (int(v) for v in c), strict=True))) for label, c in total.items()}


def median_offsets(frames: Iterable[ScoredFrame], surface_m: dict[str, float],
                   min_score: float = 0.0) -> dict[str, list[float] | None]:
    """Per label, the median of (detection - its nearest joint of the label, moved by
    `surface_m`) over every detection scoring at least `min_score` in a frame with such a joint
    (m, camera axes; None without any): a difference of definition shows as an offset that stays."""
    found: dict[str, list[np.ndarray]] = {label: [] for label in LABELS}
    for detections, reference in frames:
        for d in detections:
            joints = np.asarray(reference[d.label], np.float64).reshape(-1, 3)
            joints = joints[np.isfinite(joints).all(axis=1)]
            if d.score < min_score or not len(joints):
                continue
            delta = np.asarray(d.position) - _towards_camera(joints, surface_m.get(d.label, 0.0))
            found[d.label].append(delta[np.argmin(np.linalg.norm(delta, axis=1))])
    return {label: np.median(v, axis=0).tolist() if v else None for label, v in found.items()}


def _rates(counts: dict) -> dict:
    """Counts -> counts with recall and precision."""
    recall = counts["found"] / counts["joints"] if counts["joints"] else float("nan")
    precision = counts["right"] / counts["detections"] if counts["detections"] else float("nan")
    return {**counts, "recall": recall, "precision": precision}


def _pooled(rows: list[dict], key: str) -> dict:
    """Counts of every row's `key` scores summed, with their rates."""
    return {label: _rates({c: sum(r[key][label][c] for r in rows) for c in COUNTS}) for label in LABELS}


def sequence_frames(depth_path: Path, every: int, model: Detector | None,
                    params: TrackerParams) -> tuple[list[ScoredFrame], int, float]:
    """Detections and Kinect joints of every `every`-th frame of one sequence, the frames seen as
    the tracker sees them; also the sequence's frame count and the mean seconds per detection."""
    depth = read_depth(depth_path)
    skeleton = skeleton_path(depth_path)
    if skeleton is None:
        raise FileNotFoundError(f"no Kinect skeleton beside {depth_path}")
    joints = read_kinect_skeleton(skeleton, len(depth))
    index = {label: [KINECT_JOINTS.index(j) for j in names] for label, names in REFERENCE_JOINTS.items()}
    k = Intrinsics(FOCAL_PX, FOCAL_PX, CX, CY, WIDTH, HEIGHT)
    factor = reduction_factor(k.width, params.work_width)
    out: list[ScoredFrame] = []
    previous, seconds = None, 0.0
    for i in range(len(depth)):
        frame = reduced_frame(Frame(i, depth[i].astype(np.float32) * np.float32(0.001), k, i / FPS), factor)
        previous = preprocess(frame, params.preprocess, previous)
        if i % every:
            continue
        started = time.perf_counter()
        detections = detect_frame(frame, previous, model)
        seconds += time.perf_counter() - started
        out.append((detections, {label: joints[i, idx] for label, idx in index.items()}))
    return out, len(depth), seconds / max(len(out), 1)


def run_detect_kinect_bench(folder: Path, out_dir: Path, every: int = 3, names: list[str] | None = None,
                            model_path: Path | None = None, docs: DocsTarget | None = None) -> dict:
    """The detector on each sequence's every `every`-th frame; per-sequence and pooled scores, at
    all scores and at the tracker's min_score, with and without the surface offset."""
    paths = sequences(folder, names)
    if not paths:
        raise FileNotFoundError(f"no UTD-MHAD *_depth.mat files under {folder / 'Depth'}")
    model = Detector.load(model_path) if model_path is not None else None
    params = TrackerParams()
    min_score = params.evidence.min_score
    surface = surface_offsets()
    none = dict.fromkeys(LABELS, 0.0)
    rows, everything, started = [], [], time.perf_counter()
    for path in paths:
        frames, n, per_frame = sequence_frames(path, every, model, params)
        everything += frames
        row = {"sequence": path.stem.removesuffix("_depth"), "frames": n, "scored": len(frames),
               "detect_ms": 1000.0 * per_frame,
               "all": scores(frames, surface), "tracked": scores(frames, surface, min_score=min_score),
               "all_raw": scores(frames, none), "tracked_raw": scores(frames, none, min_score=min_score)}
        rows.append(row)
        print(f"{row['sequence']:<10} {len(frames):3d} frames  " + "  ".join(
            f"{label} R {row['tracked'][label]['recall']:.2f} P {row['tracked'][label]['precision']:.2f}"
            for label in LABELS) + f"  ({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
    out = {"every": every, "radius_m": RADIUS_M, "min_score": min_score, "surface_m": surface,
           "model": str(model_path) if model_path is not None else "tracker/observe/models/detector.yml.gz",
           "work_width": params.work_width, "rows": rows,
           "overall": {key: _pooled(rows, key) for key in ("all", "tracked", "all_raw", "tracked_raw")},
           "offset_m": median_offsets(everything, surface, min_score)}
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
    """The pooled table (both score sets, with and without the surface offset) and the
    per-sequence recall / precision."""
    surface = ", ".join(f"{label} {100 * v:.0f} cm" for label, v in out["surface_m"].items())
    radius = f"{100 * out['radius_m']:.0f} cm"
    bar = "; ".join(f"{label} recall >= {r}, precision >= {p}" for label, (r, p) in BAR.items())
    lines = [
        f"Detections (`detect_frame`, model `{out['model']}`) on real Kinect v1 sequences of UTD-MHAD",
        f"subject 1, one frame in {out['every']}, reduced to the working resolution (work_width "
        f"{out['work_width']}) and preprocessed as the tracker does, against the Kinect SDK's head, hand",
        "and foot joints (its estimate, not ground truth). Recall: Kinect's joints with a detection of",
        f"their label within {radius}; precision: detections within {radius} of a joint of their label.",
        f"Each joint is first moved towards the camera by the tracker's surface offset ({surface}).",
        f"\"all\": every detection; \"tracked\": those scoring at least min_score {out['min_score']} (what",
        f"the tracker uses). The bar: {bar}.",
        "",
        "| detections | joints moved to the surface | " + " | ".join(
            f"{label} recall | {label} precision | {label} detections / joints" for label in LABELS) + " |",
        "| --- | --- | " + " | ".join("---: | ---: | ---:" for _ in LABELS) + " |",
    ]  # fmt: skip
    for key, name, moved in (("tracked", "tracked", "yes"), ("all", "all", "yes"),
                             ("tracked_raw", "tracked", "no"), ("all_raw", "all", "no")):
        lines.append(f"| {name} | {moved} | {_pooled_cells(out['overall'][key])} |")
    frames = sum(r["scored"] for r in out["rows"])
    detect_ms = sum(r["detect_ms"] * r["scored"] for r in out["rows"]) / max(frames, 1)
    offsets = ", ".join(f"{label} {_mm(v)}" for label, v in out["offset_m"].items())
    lines += ["", f"{frames} frames scored; detection {detect_ms:.1f} ms a frame on average. Median",
              "offset of a tracked detection from the nearest joint of its label, moved to the surface",
              f"(mm; x right, y down, z away from the camera): {offsets}.", "",
              "Per sequence, recall / precision (joints moved to the surface):", "",
              "| sequence | frames | " + " | ".join(f"{label} tracked" for label in LABELS) + " | "
              + " | ".join(f"{label} all" for label in LABELS) + " |",
              "| --- | ---: | " + " | ".join("---:" for _ in range(2 * len(LABELS))) + " |"]  # fmt: skip
    for r in out["rows"]:
        cells = [_cell(r[key][label]) for key in ("tracked", "all") for label in LABELS]
        lines.append(f"| {r['sequence']} | {r['scored']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
