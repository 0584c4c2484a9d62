"""Head, hand and foot detection: geodesic extrema (AGEX) labelled by a shipped classifier.

The discriminative half of Ganapathi et al. (CVPR 2010), after Plagemann et al. (ICRA 2010):

1. AGEX (`agex`). The subject's pixels form a graph: 8-neighbours are joined where their depths
   differ by less than `AgexParams.edge_jump_m` (so an arm in front of the torso stays apart from
   it), each edge weighing the 3-D distance of its back-projected points. Dijkstra runs from the
   subject point nearest the centroid (on the largest connected piece); the point of greatest
   geodesic distance is the first extremum, it joins the sources, and so on `n_points` times.
   Each extremum keeps its pixel, 3-D point, geodesic distance from the centre and an
   orientation: the image direction from the point `orientation_length_m` back along its
   shortest path to the tip. Large images are subsampled first so that the graph's pixel pitch
   on the subject is about `target_pitch_m`, which makes the cost and the features independent
   of the sensor's resolution.
2. Features (`extremum_features`). A depth patch of fixed physical size (`PATCH_SIZE_M` across,
   `PATCH_CELLS` x `PATCH_CELLS` cells, its "up" along the extremum's orientation, depth relative
   to the tip and clipped; non-subject cells read as far), a coarser context patch twice as
   large, and a few global numbers: geodesic distance, height above the centre along the floor
   normal, and so on (`GLOBAL_FEATURES`).
3. Classification (`Detector`). OpenCV random trees (`cv2.ml.RTrees`, `models/detector.yml.gz`,
   made by `python -m tracker.bench.detect_train`) vote none / head / hand / foot with balanced class
   priors; an extremum takes the part with most votes and is kept if that part's share of the
   votes (its score) reaches the part's `min_score` (in `detector.json`, chosen by
   leave-clips-out cross-validation in training). Per frame at most one head, two hands and two
   feet are kept, the best first.

`detect_frame` runs all three on one frame, `detect_recording` on a recording (the
`python -m tracker detect --json` form of shared/CONTRACT.md), and `evaluate_detector` scores
detections against ground truth (per-class precision and recall, see `PART_RADIUS_M`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tracker.io.recording import JOINT_NAMES, Frame, Intrinsics, Recording
from tracker.observe.geodesic import NO_PREDECESSOR, components, spread_from
from tracker.observe.preprocess import Preprocessed, PreprocessParams, preprocess
from tracker.observe.reduce import reduced_frame, reduction_factor

LABELS: tuple[str, ...] = ("head", "hand", "foot")
"""The labels a detection can carry (shared/CONTRACT.md, `detect`)."""
CLASSES: tuple[str, ...] = ("none", *LABELS)
"""The classifier's classes; its integer responses index this tuple."""
MAX_PER_LABEL = {"head": 1, "hand": 2, "foot": 2}

MODEL_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODEL_DIR / "detector.yml.gz"
"""The shipped classifier; its settings sit beside it in `detector.json`."""

PATCH_SIZE_M = 0.4  # side of the local depth patch
PATCH_CELLS = 12  # cells per side
PATCH_BACK_M = 0.28  # the patch reaches this far back from the tip along the orientation
CONTEXT_SIZE_M = 0.8
CONTEXT_CELLS = 8
CONTEXT_BACK_M = 0.5
DEPTH_CLIP_M = 0.3  # relative depths are clipped to +-this; non-subject cells read +this
GLOBAL_FEATURES: tuple[str, ...] = (
    "geodesic_m",  # geodesic distance from the centre
    "selected_m",  # geodesic distance to the nearest earlier source when it was picked
    "rank",  # 0 for the first extremum
    "euclid_m",  # 3-D distance from the centre
    "height_m",  # height above the centre along "up" (floor normal, else the camera's up)
    "lateral_m",  # distance from the centre across "up"
    "depth_m",  # depth relative to the centre (negative: nearer the camera)
    "dir_up",  # 3-D direction from the orientation base to the tip, along up
    "dir_depth",  # ... along the optical axis
    "border_m",  # distance from the tip to the image border at its depth, up to 0.5 m
)
FEATURE_VERSION = 3
N_FEATURES = PATCH_CELLS**2 + CONTEXT_CELLS**2 + len(GLOBAL_FEATURES)

PART_RADIUS_M = 0.15
"""A detection is right when within this of the true part (`part_segments`)."""


@dataclass(frozen=True)
class AgexParams:
    """Settings of the geodesic-extrema search; lengths in metres.

    Attributes:
        n_points: extrema per frame (the paper's K).
        target_pitch_m: images whose pixels are finer than this on the subject are subsampled
            by a whole factor to about this pitch before the graph is built.
        edge_jump_m: largest depth step between neighbouring graph pixels at target_pitch_m
            (scaled up in proportion where the pitch is coarser).
        orientation_length_m: geodesic length walked back from a tip to set its orientation.
        min_geodesic_m: an extremum closer than this to the sources ends the search.
        min_nodes: fewer graph pixels than this give no extrema.
        median_px: median filter (3 or 5 px, 1 for none) on the graph's depth: time-of-flight
            noise of 3-4 cm at 3.5 m would otherwise cut a quarter of the edges.
        floor_clearance_m: with a floor plane, graph pixels lower than this above it are left
            out: the floor's noisy fringe stays joined to the feet and would pull their
            extrema away from the foot.
    """

    n_points: int = 8
    target_pitch_m: float = 0.015
    edge_jump_m: float = 0.06
    orientation_length_m: float = 0.12
    min_geodesic_m: float = 0.08
    min_nodes: int = 40
    median_px: int = 5
    floor_clearance_m: float = 0.08


@dataclass(frozen=True, eq=False)
class Extremum:
    """One geodesic extremum. pixel: (u, v) in the full image; position: (3,) camera frame, m;
    orientation: unit (du, dv) image direction pointing out of the tip; base: (3,) point
    orientation_length_m back along the path."""

    pixel: tuple[int, int]
    position: np.ndarray
    geodesic_m: float
    selected_m: float
    orientation: tuple[float, float]
    base: np.ndarray
    rank: int


@dataclass(frozen=True, eq=False)
class AgexResult:
    """The extrema of one frame and the graph's frame of reference."""

    extrema: tuple[Extremum, ...]
    centre: np.ndarray | None  # (3,) the source of the first Dijkstra run
    up: np.ndarray  # (3,) unit "up" in the camera frame
    step: int  # subsampling factor used
    depth: np.ndarray | None = None  # the graph's (subsampled, smoothed) subject depth
    intrinsics: Intrinsics | None = None  # ... and its camera
    full_intrinsics: Intrinsics | None = None  # the camera of the full image


@dataclass(frozen=True)
class Detection:
    """A labelled extremum. position: (3,) metres, camera frame; pixel: (u, v) full image;
    orientation: unit (du, dv) image direction out of the tip; score: the classifier's share
    of votes for `label` (0-1); geodesic_m: geodesic distance from the body centre."""

    label: str
    position: tuple[float, float, float]
    score: float
    pixel: tuple[int, int]
    orientation: tuple[float, float]
    geodesic_m: float

    def as_json(self) -> dict[str, Any]:
        """The contract's form: label, position, score."""
        return {
            "label": self.label,
            "position": [round(float(v), 4) for v in self.position],
            "score": round(float(self.score), 4),
        }


# ---------------------------------------------------------------------------------------------
# 1. AGEX


def agex(
    subject_depth: np.ndarray,
    intrinsics: Intrinsics,
    params: AgexParams = AgexParams(),
    floor: np.ndarray | None = None,
) -> AgexResult:
    """Geodesic extrema of the subject (`subject_depth`: (H, W) metres, 0 off the subject).

    `floor` (the (4,) plane of `Preprocessed.floor_plane`, normal up) sets "up" and lets the
    graph leave out the floor's noisy fringe around the feet; without it up is the camera's -y.
    """
    if floor is None:
        up = np.array([0.0, -1.0, 0.0])
    else:
        up = np.asarray(floor[:3], dtype=np.float64) / np.linalg.norm(floor[:3])
    empty = AgexResult((), None, up, 1)
    depth = np.asarray(subject_depth, dtype=np.float32)
    k = intrinsics
    full_mask = depth > 0
    if np.count_nonzero(full_mask) < params.min_nodes:
        return empty
    # Subsample so the pitch on the subject is about target_pitch_m.
    pitch = float(np.median(depth[full_mask])) / math.sqrt(k.fx * k.fy)
    step = max(1, int(math.floor(params.target_pitch_m / pitch + 0.5)))
    off = step // 2
    mask = depth[off::step, off::step] > 0
    if np.count_nonzero(mask) < params.min_nodes:
        return AgexResult((), None, up, step)
    z = _smoothed(depth[off::step, off::step], mask, params.median_px)
    ray_x, ray_y = k.pixel_rays()
    rx = ray_x[off::step][: z.shape[1]]
    ry = ray_y[off::step][: z.shape[0]]
    xs = z * rx[None, :]
    ys = z * ry[:, None]
    if floor is not None and params.floor_clearance_m > 0:
        na, nb, nc, nd = (float(v) for v in floor)
        mask &= xs * na + ys * nb + z * nc + nd >= params.floor_clearance_m
        z = np.where(mask, z, np.float32(0))
    n = int(np.count_nonzero(mask))
    if n < params.min_nodes:
        return AgexResult((), None, up, step)
    index = np.full(z.shape, -1, np.int64)
    index[mask] = np.arange(n)
    rows_img, cols_img = np.nonzero(mask)
    pts = np.stack([xs[mask], ys[mask], z[mask]], axis=1).astype(np.float64)

    jump = params.edge_jump_m * max(1.0, step * pitch / params.target_pitch_m)
    xs, ys = np.ascontiguousarray(xs, np.float32), np.ascontiguousarray(ys, np.float32)
    z = np.ascontiguousarray(z, np.float32)
    rows_img, cols_img = rows_img.astype(np.int64), cols_img.astype(np.int64)
    # The largest connected piece; the centre is its point nearest its centroid.
    piece = components(index, rows_img, cols_img, z, jump)
    main = piece == np.argmax(np.bincount(piece))
    if np.count_nonzero(main) < params.min_nodes:
        return AgexResult((), None, up, step)
    main_idx = np.flatnonzero(main)
    centroid = pts[main].mean(axis=0)
    centre_node = int(main_idx[np.argmin(np.sum((pts[main] - centroid) ** 2, axis=1))])
    centre = pts[centre_node]

    dist, pred = np.full(n, np.inf), np.full(n, NO_PREDECESSOR, np.int64)
    spread_from(centre_node, index, rows_img, cols_img, xs, ys, z, jump, dist, pred)
    from_centre = dist.copy()
    extrema: list[Extremum] = []
    for rank in range(params.n_points):
        reach = np.where(np.isfinite(dist), dist, -1.0)
        tip = int(np.argmax(reach))
        if reach[tip] < params.min_geodesic_m:
            break
        # Walk back along the shortest path for the orientation.
        node = tip
        while pred[node] >= 0 and dist[tip] - dist[node] < params.orientation_length_m:
            node = int(pred[node])
        tip_uv = np.array([cols_img[tip], rows_img[tip]], dtype=np.float64) * step + off
        base_uv = np.array([cols_img[node], rows_img[node]], dtype=np.float64) * step + off
        if node == tip:  # no path back (cannot happen past the centre): point away from it
            base_uv = np.array([cols_img[centre_node], rows_img[centre_node]], float) * step + off
        direction = tip_uv - base_uv
        length = float(np.hypot(*direction))
        orientation = (0.0, -1.0) if length < 1e-9 else (direction[0] / length, direction[1] / length)
        extrema.append(
            Extremum(
                pixel=(int(tip_uv[0]), int(tip_uv[1])),
                position=pts[tip].copy(),
                geodesic_m=float(from_centre[tip]),
                selected_m=float(dist[tip]),
                orientation=(float(orientation[0]), float(orientation[1])),
                base=pts[node].copy(),
                rank=rank,
            )
        )
        spread_from(tip, index, rows_img, cols_img, xs, ys, z, jump, dist, pred)  # the nearest source
    small = Intrinsics(
        k.fx / step, k.fy / step, (k.cx - off) / step, (k.cy - off) / step, z.shape[1], z.shape[0]
    )
    return AgexResult(tuple(extrema), centre, up, step, z, small, k)


def _smoothed(z: np.ndarray, mask: np.ndarray, ksize: int) -> np.ndarray:
    """Median-filtered depth on `mask` (0 elsewhere); pixels off the mask take their nearest
    mask pixel's depth first, so the silhouette neither shrinks nor bends toward 0."""
    if ksize <= 1:
        return np.where(mask, z, np.float32(0))
    _, nearest = cv2.distanceTransformWithLabels(
        (~mask).view(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL
    )
    rows, cols = np.nonzero(mask)  # labels number the zero pixels in row-major order, from 1
    filled = z[rows, cols][nearest - 1]
    out = cv2.medianBlur(np.ascontiguousarray(filled, dtype=np.float32), ksize)
    return np.where(mask, out, np.float32(0))


# ---------------------------------------------------------------------------------------------
# 2. Features


def _patch(
    depth: np.ndarray,
    k: Intrinsics,
    tip: np.ndarray,
    orientation: tuple[float, float],
    size_m: float,
    cells: int,
    back_m: float,
) -> np.ndarray:
    """(cells * cells,) relative depth of a square patch whose up is `orientation`."""
    z_tip = float(tip[2])
    # The orientation as a metric direction in the image plane at the tip's depth.
    ou, ov = orientation[0] / k.fx, orientation[1] / k.fy
    norm = math.hypot(ou, ov) or 1.0
    ou, ov = ou / norm, ov / norm
    pu, pv = -ov, ou  # across
    cell = size_m / cells
    along = (size_m - back_m) - (np.arange(cells) + 0.5) * cell  # out of the tip; top row first
    across = (np.arange(cells) + 0.5) * cell - size_m / 2
    a = along[:, None]
    b = across[None, :]
    x = tip[0] + a * ou + b * pu  # metric offsets in the plane z = z_tip
    y = tip[1] + a * ov + b * pv
    u = np.rint(k.fx * x / z_tip + k.cx).astype(np.int64)
    v = np.rint(k.fy * y / z_tip + k.cy).astype(np.int64)
    inside = (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    d = np.zeros(u.shape, np.float32)
    d[inside] = depth[v[inside], u[inside]]
    rel = np.where(d > 0, np.clip(d - z_tip, -DEPTH_CLIP_M, DEPTH_CLIP_M), DEPTH_CLIP_M)
    return rel.astype(np.float32).ravel()


def _border_distance(pixel: tuple[int, int], k: Intrinsics, z: float) -> float:
    """Metres (at depth z) from a pixel to the nearest image border, at most 0.5: a body cut by
    the border ends there too, which looks like a tip."""
    u, v = pixel
    px = min(u + 0.5, k.width - 0.5 - u, v + 0.5, k.height - 0.5 - v) / math.sqrt(k.fx * k.fy)
    return min(0.5, max(0.0, px * z))


def extremum_features(result: AgexResult) -> np.ndarray:
    """(len(result.extrema), N_FEATURES) float32 classifier input; patches are read from the
    graph's smoothed depth, so they look alike whatever the sensor's resolution."""
    out = np.zeros((len(result.extrema), N_FEATURES), np.float32)
    if result.centre is None or result.depth is None or result.full_intrinsics is None:
        return out
    depth, k = result.depth, result.intrinsics
    k0 = result.full_intrinsics
    up = result.up
    n_local = PATCH_CELLS**2
    n_context = CONTEXT_CELLS**2
    for i, e in enumerate(result.extrema):
        out[i, :n_local] = _patch(
            depth, k, e.position, e.orientation, PATCH_SIZE_M, PATCH_CELLS, PATCH_BACK_M
        )
        out[i, n_local : n_local + n_context] = _patch(
            depth, k, e.position, e.orientation, CONTEXT_SIZE_M, CONTEXT_CELLS, CONTEXT_BACK_M
        )
        offset = e.position - result.centre
        height = float(offset @ up)
        direction = e.position - e.base
        dnorm = float(np.linalg.norm(direction)) or 1.0
        out[i, n_local + n_context :] = (
            e.geodesic_m,
            e.selected_m,
            e.rank,
            float(np.linalg.norm(offset)),
            height,
            float(np.linalg.norm(offset - height * up)),
            float(offset[2]),
            float(direction @ up) / dnorm,
            float(direction[2]) / dnorm,
            _border_distance(e.pixel, k0, float(e.position[2])),
        )
    return out


# ---------------------------------------------------------------------------------------------
# 3. Classification


class DetectorError(RuntimeError):
    """The classifier file is missing or does not match this code."""


class Detector:
    """The trained classifier and the AGEX settings it was trained with (load once: `load`)."""

    def __init__(self, trees: Any, agex_params: AgexParams, meta: dict[str, Any]) -> None:
        self.trees = trees
        self.agex_params = agex_params
        self.meta = meta
        self.min_score: dict[str, float] = {
            label: float(meta.get("min_score", {}).get(label, 0.0)) for label in LABELS
        }

    @classmethod
    def load(cls, path: str | Path = DEFAULT_MODEL) -> Detector:
        """Read a model written by `tracker.bench.detect_train` (no pickle: OpenCV's file storage)."""
        path = Path(path)
        meta_path = _meta_path(path)
        if not path.is_file() or not meta_path.is_file():
            raise DetectorError(
                f"detector model {path} (with {meta_path.name}) not found; "
                "run `python -m tracker.bench.detect_train` to make it."
            )
        meta = json.loads(meta_path.read_text())
        if meta.get("feature_version") != FEATURE_VERSION or meta.get("n_features") != N_FEATURES:
            raise DetectorError(
                f"detector model {path} was trained for other features (version "
                f"{meta.get('feature_version')}); run `python -m tracker.bench.detect_train` again."
            )
        trees = cv2.ml.RTrees_load(str(path))
        if trees.empty() or trees.getVarCount() != N_FEATURES:
            raise DetectorError(f"detector model {path} is unreadable; remake it with detect_train.")
        return cls(trees, AgexParams(**meta["agex"]), meta)

    def probabilities(self, features: np.ndarray) -> np.ndarray:
        """(N, N_FEATURES) -> (N, len(CLASSES)) shares of tree votes."""
        features = np.ascontiguousarray(features, dtype=np.float32)
        if not len(features):
            return np.zeros((0, len(CLASSES)))
        votes = self.trees.getVotes(features, 0)
        classes = votes[0].astype(int)
        out = np.zeros((len(features), len(CLASSES)))
        out[:, classes] = votes[1:]
        return out / np.maximum(out.sum(axis=1, keepdims=True), 1)

    def detect(self, frame: Frame, pre: Preprocessed) -> list[Detection]:
        """Detections of one preprocessed frame, best first."""
        k = frame.intrinsics
        result = agex(pre.subject_depth, k, self.agex_params, pre.floor_plane)
        if not result.extrema:
            return []
        probs = self.probabilities(extremum_features(result))
        best = 1 + probs[:, 1:].argmax(axis=1)
        found = []
        for e, c, p in zip(result.extrema, best, probs, strict=True):
            if p[c] <= 0 or p[c] < self.min_score[CLASSES[c]]:
                continue
            found.append(
                Detection(
                    label=CLASSES[c],
                    position=tuple(float(v) for v in e.position),
                    score=float(p[c]),
                    pixel=e.pixel,
                    orientation=e.orientation,
                    geodesic_m=e.geodesic_m,
                )
            )
        found.sort(key=lambda d: -d.score)
        kept, counts = [], dict.fromkeys(LABELS, 0)
        for d in found:
            if counts[d.label] < MAX_PER_LABEL[d.label]:
                counts[d.label] += 1
                kept.append(d)
        return kept


def _meta_path(model_path: Path) -> Path:
    """The settings file beside a model: detector.yml.gz -> detector.json."""
    return model_path.with_name(model_path.name.removesuffix(".gz").removesuffix(".yml") + ".json")


_CACHE: dict[Path, Detector] = {}


def load_detector(path: str | Path = DEFAULT_MODEL) -> Detector:
    """The detector in `path`, read once per process."""
    key = Path(path).resolve()
    if key not in _CACHE:
        _CACHE[key] = Detector.load(key)
    return _CACHE[key]


def detect_frame(
    frame: Frame, pre: Preprocessed | None = None, model: Detector | None = None
) -> list[Detection]:
    """Head, hand and foot detections in one frame, best first (preprocesses it if `pre` is None)."""
    if pre is None:
        pre = preprocess(frame)
    return (model or load_detector()).detect(frame, pre)


def detect_recording(
    rec: Recording | Iterable[Frame],
    model: Detector | None = None,
    params: PreprocessParams | None = None,
    work_width: int | None = None,
) -> dict[str, Any]:
    """Every frame's detections in the contract's JSON form: {"frames": [[{...}, ...], ...]}.

    With `work_width`, frames wider than it are reduced first as the tracker reduces them
    (tracker.observe.reduce), so that these are the detections tracking sees."""
    model = model or load_detector()
    params = params or PreprocessParams()
    frames, previous = [], None
    for frame in rec:
        if work_width is not None:
            frame = reduced_frame(frame, reduction_factor(frame.intrinsics.width, work_width))
        previous = preprocess(frame, params, previous)
        frames.append([d.as_json() for d in model.detect(frame, previous)])
    return {"frames": frames}


# ---------------------------------------------------------------------------------------------
# Ground truth and scoring

_J = {name: i for i, name in enumerate(JOINT_NAMES)}


def part_segments(gt: np.ndarray) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """The true parts of one frame's (16, 3) vocabulary joints as 3-D segments (start, end).

    The vocabulary has no hand or toe tips, so they are estimated: head from its centre to
    0.1 m beyond it, away from the neck; hand from the wrist to 0.15 m beyond it along the
    forearm; foot from the ankle 0.05 m down the shin and 0.15 m forward (the body's forward
    direction with the shin's component removed). Parts whose joints are unknown are left out.
    """
    out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {label: [] for label in LABELS}
    gt = np.asarray(gt, dtype=np.float64)

    def unit(v: np.ndarray) -> np.ndarray:
        n = float(np.linalg.norm(v))
        return v / n if n > 1e-9 else np.zeros(3)

    def known(*names: str) -> bool:
        return all(np.isfinite(gt[_J[n]]).all() for n in names)

    if known("head", "neck"):
        head = gt[_J["head"]]
        out["head"].append((head, head + 0.1 * unit(head - gt[_J["neck"]])))
    for side in ("left", "right"):
        if known(f"{side}_wrist", f"{side}_elbow"):
            wrist = gt[_J[f"{side}_wrist"]]
            out["hand"].append((wrist, wrist + 0.15 * unit(wrist - gt[_J[f"{side}_elbow"]])))
    if known("left_hip", "right_hip", "pelvis", "neck"):
        up = unit(gt[_J["neck"]] - gt[_J["pelvis"]])
        forward = unit(np.cross(gt[_J["left_hip"]] - gt[_J["right_hip"]], up))
    else:
        forward = None
    for side in ("left", "right"):
        if known(f"{side}_ankle", f"{side}_knee"):
            ankle = gt[_J[f"{side}_ankle"]]
            shin = unit(ankle - gt[_J[f"{side}_knee"]])
            tip = ankle + 0.05 * shin
            if forward is not None:
                tip = tip + 0.15 * unit(forward - (forward @ shin) * shin)
            out["foot"].append((ankle, tip))
    return out


def segment_distance(point: np.ndarray, segment: tuple[np.ndarray, np.ndarray]) -> float:
    """3-D distance from `point` to a segment (start, end)."""
    a, b = segment
    ab = b - a
    t = float(np.clip((point - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(point - (a + t * ab)))


def label_extrema(positions: np.ndarray, gt: np.ndarray, radius: float = PART_RADIUS_M) -> np.ndarray:
    """Training labels (indices into CLASSES) of (N, 3) extremum points for one frame's joints:
    the nearest part within `radius`, else none."""
    parts = part_segments(gt)
    labels = np.zeros(len(positions), np.int32)
    for i, p in enumerate(np.asarray(positions, dtype=np.float64)):
        best = radius
        for c, label in enumerate(LABELS, start=1):
            for seg in parts[label]:
                d = segment_distance(p, seg)
                if d < best:
                    best, labels[i] = d, c
    return labels


def part_visible(
    segment: tuple[np.ndarray, np.ndarray],
    pre: Preprocessed,
    k: Intrinsics,
    in_front_m: float = 0.15,
    behind_m: float = 0.05,
    samples: int = 5,
    min_share: float = 0.4,
) -> bool:
    """Whether a part is in view: at least `min_share` of points along its segment project onto
    subject pixels whose depth is at most `in_front_m` nearer or `behind_m` farther than them
    (the surface of a limb lies a few centimetres in front of its axis)."""
    a, b = segment
    t = np.linspace(0.0, 1.0, samples)[:, None]
    points = a + t * (b - a)
    uv = np.rint(k.project(points))
    ok = 0
    for (u, v), p in zip(uv, points, strict=True):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        u, v = int(u), int(v)
        if 0 <= u < k.width and 0 <= v < k.height and pre.subject_mask[v, u]:
            d = float(pre.subject_depth[v, u])
            ok += p[2] - in_front_m <= d <= p[2] + behind_m
    return ok >= min_share * samples


def evaluate_detector(
    recordings: Sequence[Recording],
    model: Detector | None = None,
    radius: float = PART_RADIUS_M,
    frames: slice | None = None,
) -> dict[str, dict[str, float]]:
    """Per-class precision and recall over every frame with ground truth.

    Detections, best first, each take the nearest unmatched true part of their label within
    `radius` (distance to its segment, `part_segments`); unmatched ones are false positives.
    Precision = matched / detections; recall = matched visible parts / visible parts
    (`part_visible`), so parts hidden behind the body or outside the image do not count
    against recall. Returns {label: {precision, recall, detections, true_positives, visible,
    visible_found}} and "frames".
    """
    model = model or load_detector()
    stats = {label: dict.fromkeys(("detections", "tp", "visible", "visible_found"), 0) for label in LABELS}
    n_frames = 0
    for rec in recordings:
        previous = None
        indices = range(len(rec))[frames] if frames is not None else range(len(rec))
        for i in indices:
            frame = rec.frame(i)
            previous = preprocess(frame, PreprocessParams(), previous)
            if frame.gt_joints is None or not np.isfinite(frame.gt_joints).any():
                continue
            n_frames += 1
            parts = part_segments(frame.gt_joints)
            detections = model.detect(frame, previous)
            for label in LABELS:
                segs = parts[label]
                visible = [part_visible(s, previous, frame.intrinsics) for s in segs]
                matched = [False] * len(segs)
                for d in (d for d in detections if d.label == label):
                    stats[label]["detections"] += 1
                    dists = [
                        math.inf if matched[j] else segment_distance(np.array(d.position), s)
                        for j, s in enumerate(segs)
                    ]
                    if dists and min(dists) < radius:
                        j = int(np.argmin(dists))
                        matched[j] = True
                        stats[label]["tp"] += 1
                stats[label]["visible"] += sum(visible)
                stats[label]["visible_found"] += sum(m and v for m, v in zip(matched, visible, strict=True))
    out: dict[str, Any] = {}
    for label, s in stats.items():
        out[label] = {
            "precision": float(s["tp"] / s["detections"]) if s["detections"] else math.nan,
            "recall": float(s["visible_found"] / s["visible"]) if s["visible"] else math.nan,
            "detections": int(s["detections"]),
            "true_positives": int(s["tp"]),
            "visible": int(s["visible"]),
            "visible_found": int(s["visible_found"]),
        }
    out["frames"] = n_frames
    return out
