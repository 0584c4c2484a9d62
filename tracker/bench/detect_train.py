"""Train the head/hand/foot classifier of `tracker.observe.detect` on synthetic recordings.

    .venv/bin/python -m tracker.bench.detect_train [--cache DIR] [--motion-dir DIR] [--out DIR]
        [--kinect N] [--work-width PX] [--agex-points N]

with no options remakes `tracker/observe/models/detector.yml.gz` and `tracker/observe/models/detector.json`
byte for byte: the 34 training recordings come from `training_specs()` (fixed clips, windows,
scenes, body shapes and noise seeds; 1,171 frames at 10 frames/s, 30 of them SR4000 176x144,
4 a 320x240 Kinect-like camera), frames and recordings are read in a fixed order, and OpenCV's
random trees run on one thread from a fixed seed. BLAS is held to one thread too (set before
numpy loads; it also makes the retargeting three times faster on a busy two-core machine).
A full run takes about 7 minutes on this two-core machine with other jobs running (434 s at a
load of 3-4; 13 minutes at a load of 7), almost all of it rendering the recordings; `--cache
DIR` keeps them, after which a rerun takes about a minute and gives the same files.

Steps: render the recordings (`tracker.bench.synth.generate`), preprocess each frame and find its
AGEX extrema, label each extremum by the nearest true part within `detect.PART_RADIUS_M`
(`detect.label_extrema`, otherwise "none"), choose per-label score thresholds by
leave-clips-out cross-validation (`choose_thresholds`), train the forest on everything, write
it, and score it on the held-out bundled recordings. None of their clips (`recordings/*.npz`:
max_131_02, daz_14_07, daz_14_08) is used for training.

Trials (not the shipped model; give `--out`): `--kinect N` adds N recordings of a Kinect v1-like
structured-light camera (`kinect_specs`: 320x240 and 640x480, half of them person-segmented as
UTD-MHAD gives it, tracker.bench.structured_light), and `--work-width PX` reduces every training
frame as the tracker does (tracker.observe.reduce; the tracker's default is 176) before
preprocessing, so the classifier learns from what it will be shown, and `--agex-points N` looks
for N geodesic extrema a frame instead of `AgexParams.n_points` (the model carries it).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy: see the module docstring
os.environ["OMP_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from dataclasses import replace as replaced  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tracker.bench.structured_light import StructuredLight, kinect_depth  # noqa: E402
from tracker.bench.synth import ClipSpec, Scene, SensorModel, generate, plane_depths  # noqa: E402
from tracker.io.recording import Recording, load_recording  # noqa: E402
from tracker.model.shape import BodyShape  # noqa: E402
from tracker.observe import detect  # noqa: E402
from tracker.observe.preprocess import PreprocessParams, preprocess  # noqa: E402
from tracker.observe.reduce import reduced_frame, reduction_factor  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MOTION_DIR = REPO.parent / "shared" / "motion"
HELD_OUT_DIR = REPO / "recordings"  # the bundled recordings: no training clip is theirs

SR4000 = SensorModel(fps=10.0)  # 10 frames/s: more distinct poses per rendered frame
KINECT_HALF = SensorModel(
    width=320, height=240, hfov_deg=57.0, vfov_deg=45.0, fps=10.0, noise_m=0.003, supersample=2
)
# Rendered clean (no range noise, no mixed pixels, no dropouts) for `StructuredLight` to measure.
KINECT_V1_CLEAN = SensorModel(width=640, height=480, hfov_deg=57.0, vfov_deg=45.0, fps=10.0, noise_m=0.0,
                              dropout=0.0, dropout_cos=0.02, max_range_m=8.0, supersample=1,
                              mixing_gap_m=100.0)  # fmt: skip
KINECT_V1_QVGA_CLEAN = replaced(KINECT_V1_CLEAN, width=320, height=240, supersample=2)
# Clips with the most arm movement first: the real Kinect sequences are mostly arm gestures.
KINECT_CLIPS = ("daz_13_39.bvh", "daz_13_40.bvh", "daz_13_10_first1500.bvh", "daz_05_01.bvh",
                "max_131_01.bvh", "mb_01_01_playground_jumps_first2000.bvh", "daz_02_01_walk.bvh",
                "mb_12_03_walk.bvh")  # fmt: skip

# (clip, first second, last second); frame 0 of the cgspeed clips is a T-pose.
CLIPS: tuple[tuple[str, float, float], ...] = (
    ("daz_02_01_walk.bvh", 0.1, 2.8),
    ("daz_05_01.bvh", 0.1, 4.9),
    ("daz_13_10_first1500.bvh", 0.1, 12.4),
    ("daz_13_39.bvh", 0.1, 2.85),
    ("daz_13_40.bvh", 0.1, 2.6),
    ("max_131_01.bvh", 0.2, 8.2),
    ("mb_01_01_playground_jumps_first2000.bvh", 0.2, 16.6),
    ("mb_12_03_walk.bvh", 0.2, 4.6),
)
WINDOW_S = 4.0

FOREST = {"max_depth": 14, "min_sample_count": 4, "active_vars": 24, "trees": 80}
TARGET_PRECISION = 0.95  # per extremum, out of fold: what the thresholds are chosen for
THRESHOLD_GRID = tuple(round(0.2 + 0.025 * i, 3) for i in range(17))  # 0.2 ... 0.6


@dataclass(frozen=True)
class TrainingSpec:
    """One training recording: what to render and with which sensor."""

    clip: ClipSpec
    sensor: SensorModel

    def key(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class KinectSpec(TrainingSpec):
    """A training recording rendered clean and then measured by a structured-light camera
    (`as_seen`), person-segmented or not."""

    light: StructuredLight = StructuredLight()
    segmented: bool = False

    def as_seen(self, rec: Recording) -> Recording:
        """The rendered recording as the structured-light camera gives it (seeded: the same
        every time)."""
        rng = np.random.default_rng(self.clip.seed)
        k = rec.intrinsics
        background = plane_depths(self.clip.scene, k) if self.segmented else None
        depth = np.stack([kinect_depth(d * 0.001, k, self.light, rng, background) for d in rec.depth])
        return replaced(rec, depth=np.round(depth * 1000.0).astype(np.uint16))


def _scene(rng: np.random.Generator, near_m: float, far_m: float = 4.3, heading_deg: float = 70.0) -> Scene:
    """A seeded room, person and camera: the camera aimed at about hip height from near_m-far_m,
    so the body is mostly in view, as the bundled recordings and a real set-up have it."""
    shape = BodyShape.for_height(float(rng.uniform(1.55, 1.95))).with_limbs(
        arm_factor=float(rng.uniform(0.95, 1.06)), leg_factor=float(rng.uniform(0.96, 1.04))
    )
    distance = float(rng.uniform(near_m, far_m))
    height = float(rng.uniform(0.8, 1.4))
    aim = float(rng.uniform(0.8, 1.1))  # the camera looks at about hip height: whole body in view
    return Scene(
        camera_height_m=height,
        camera_tilt_deg=math.degrees(math.atan2(height - aim, distance)),
        subject_distance_m=distance,
        wall_distance_m=distance + float(rng.uniform(0.9, 3.0)),
        heading_deg=float(rng.uniform(-heading_deg, heading_deg)),
        subject_shape=shape,
    )


def training_specs() -> list[TrainingSpec]:
    """The fixed list of training recordings: every clip cut into windows of at most WINDOW_S,
    twice with the SR4000 (the second pass shifted by half a frame, another person and room),
    and a few windows with a 320x240 Kinect-like camera. Scenes come from a seeded generator
    (`_scene`): 3-4.3 m away (2.4 m for the wider Kinect-like view)."""
    rng = np.random.default_rng(20100613)
    specs: list[TrainingSpec] = []

    def scene(near_m: float) -> Scene:
        return _scene(rng, near_m)

    seed = 1000
    for shift in (0.0, 0.05):
        for clip, first, last in CLIPS:
            start = first + shift
            while last - start > 0.5:
                length = min(WINDOW_S, last - start)
                seed += 1
                spec = ClipSpec(clip, round(start, 3), round(length, 3), scene(3.0), seed, amplitude=False)
                specs.append(TrainingSpec(spec, SR4000))
                start += length
    for clip, first, last in CLIPS[1:8:2]:
        seed += 1
        length = min(3.0, last - first)
        spec = ClipSpec(clip, first + 0.02, length, scene(2.4), seed, amplitude=False)
        specs.append(TrainingSpec(spec, KINECT_HALF))
    return specs


def kinect_specs(n: int) -> list[KinectSpec]:
    """`n` windows of WINDOW_S for the structured-light camera, from KINECT_CLIPS in turn: people
    2-3.4 m away and facing the camera within 45 degrees (as in the real sequences), 320x240
    and 640x480 in pairs, every other one person-segmented, the projector on either side."""
    rng = np.random.default_rng(20150927)
    spans = {clip: (first, last) for clip, first, last in CLIPS}
    specs = []
    for i in range(n):
        clip = KINECT_CLIPS[i % len(KINECT_CLIPS)]
        first, last = spans[clip]
        length = min(WINDOW_S, last - first)
        start = round(float(rng.uniform(first, last - length)), 3)
        scene = _scene(rng, 2.0, 3.4, 45.0)
        sensor = KINECT_V1_QVGA_CLEAN if i % 4 < 2 else KINECT_V1_CLEAN
        light = StructuredLight(projector_right=bool(rng.random() < 0.5))
        spec = ClipSpec(clip, start, round(length, 3), scene, 5000 + i, amplitude=False)
        specs.append(KinectSpec(spec, sensor, light, segmented=i % 2 == 0))
    return specs


def recording_features(
    rec, agex_params: detect.AgexParams, work_width: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, N_FEATURES) features, (N,) labels and (N,) frame indices of every extremum of `rec`;
    with `work_width`, each frame first reduced as the tracker reduces it."""
    feats, labels, frames = [], [], []
    previous = None
    for frame in rec:
        if work_width is not None:
            frame = reduced_frame(frame, reduction_factor(frame.intrinsics.width, work_width))
        previous = preprocess(frame, PreprocessParams(), previous)
        result = detect.agex(previous.subject_depth, frame.intrinsics, agex_params, previous.floor_plane)
        if not result.extrema or frame.gt_joints is None:
            continue
        feats.append(detect.extremum_features(result))
        labels.append(detect.label_extrema(np.array([e.position for e in result.extrema]), frame.gt_joints))
        frames.append(np.full(len(result.extrema), frame.index))
    if not feats:
        return np.zeros((0, detect.N_FEATURES), np.float32), np.zeros(0, np.int32), np.zeros(0, int)
    return np.concatenate(feats), np.concatenate(labels), np.concatenate(frames)


def train_forest(features: np.ndarray, labels: np.ndarray) -> cv2.ml.RTrees:
    """Random trees on one thread from a fixed seed (deterministic)."""
    cv2.setNumThreads(1)
    cv2.setRNGSeed(0)
    trees = cv2.ml.RTrees_create()
    trees.setMaxDepth(FOREST["max_depth"])
    trees.setMinSampleCount(FOREST["min_sample_count"])
    trees.setActiveVarCount(FOREST["active_vars"])
    trees.setCalculateVarImportance(False)
    trees.setTermCriteria((cv2.TERM_CRITERIA_MAX_ITER, FOREST["trees"], 0))
    # Balanced classes: "none" extrema outnumber each part three to four times.
    counts = np.bincount(labels, minlength=len(detect.CLASSES)).astype(np.float64)
    trees.setPriors((counts.sum() / np.maximum(counts, 1) / len(counts)).astype(np.float32)[None])
    var_type = np.zeros(detect.N_FEATURES + 1, np.uint8)  # ordered features ...
    var_type[-1] = cv2.ml.VAR_CATEGORICAL  # ... and a class response
    data = cv2.ml.TrainData_create(
        np.ascontiguousarray(features, np.float32), cv2.ml.ROW_SAMPLE,
        labels.astype(np.int32), varType=var_type,
    )  # fmt: skip
    trees.train(data)
    return trees


def choose_thresholds(
    features: np.ndarray, labels: np.ndarray, groups: np.ndarray, frames: np.ndarray, folds: int = 4
) -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """Per-label minimum scores from leave-clips-out cross-validation on the training set.

    The clips (`groups`) are dealt into `folds` sets; each set's extrema are scored by trees
    trained on the others, so the scores behave as on unseen motions. Detection then runs as
    `Detector.detect` does (per frame, `frames` numbering them, best first, at most
    MAX_PER_LABEL each), and a label's threshold is the lowest on THRESHOLD_GRID at which its
    detections' precision still reaches TARGET_PRECISION. Returns the thresholds and the
    out-of-fold precision and recall (of extrema labelled with the part) at them.
    """
    probs = np.zeros((len(labels), len(detect.CLASSES)))
    fold_of = groups % folds
    for fold in range(folds):
        test = fold_of == fold
        trees = train_forest(features[~test], labels[~test])
        probs[test] = detect.Detector(trees, detect.AgexParams(), {}).probabilities(features[test])
    best = 1 + probs[:, 1:].argmax(axis=1)
    score = probs[np.arange(len(labels)), best]
    # Rank of each extremum among its frame's extrema of the same best label, by score.
    order = np.lexsort((-score, best, frames))
    rank = np.zeros(len(labels), int)
    for i in range(1, len(order)):
        a, b = order[i - 1], order[i]
        rank[b] = rank[a] + 1 if (frames[a], best[a]) == (frames[b], best[b]) else 0

    def said(c: int, t: float) -> np.ndarray:
        """Extrema detected as part c with threshold t (the top ones of their frame)."""
        above = (best == c) & (score >= t)
        # Among the frame's above-threshold extrema of c, the cap keeps the best ones; the
        # ones below t sort after them, so the rank among all equals the rank among these.
        return above & (rank < detect.MAX_PER_LABEL[detect.LABELS[c - 1]])

    thresholds, report = {}, {}
    for c, label in enumerate(detect.LABELS, start=1):
        chosen = THRESHOLD_GRID[-1]
        for t in THRESHOLD_GRID:
            kept = said(c, t)
            if kept.any() and np.mean(labels[kept] == c) >= TARGET_PRECISION:
                chosen = t
                break
        kept = said(c, chosen)
        thresholds[label] = float(chosen)
        report[label] = {
            "precision": round(float(np.mean(labels[kept] == c)) if kept.any() else math.nan, 4),
            "recall": round(float(np.sum(kept & (labels == c)) / max(np.sum(labels == c), 1)), 4),
        }
    return thresholds, report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracker.bench.detect_train", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--motion-dir", default=str(DEFAULT_MOTION_DIR), help="the BVH clips")
    parser.add_argument("--cache", help="keep generated training recordings here (default: a temp folder)")
    parser.add_argument("--out", default=str(detect.MODEL_DIR), help="where to write the model")
    parser.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation")
    parser.add_argument("--kinect", type=int, default=0, metavar="N",
                        help="trial: add N structured-light Kinect v1-like recordings")
    parser.add_argument("--work-width", type=int, metavar="PX",
                        help="trial: reduce every frame to this width as the tracker does (it uses 176)")
    parser.add_argument("--agex-points", type=int, metavar="N", help="trial: N geodesic extrema a frame")
    args = parser.parse_args(argv)
    trial = [f"--kinect {args.kinect}"] if args.kinect else []
    if args.work_width:
        trial.append(f"--work-width {args.work_width}")
    if args.agex_points:
        trial.append(f"--agex-points {args.agex_points}")
    if trial and Path(args.out).resolve() == detect.MODEL_DIR.resolve():
        print("a trial (--kinect, --work-width, --agex-points) is not the shipped model: pass --out DIR",
              file=sys.stderr)
        return 2
    motion_dir = Path(args.motion_dir)
    if not motion_dir.is_dir():
        print(f"motion folder {motion_dir} not found; pass --motion-dir with the BVH clips", file=sys.stderr)
        return 2
    started = time.perf_counter()
    agex_params = detect.AgexParams()
    if args.agex_points:
        agex_params = replaced(agex_params, n_points=args.agex_points)
    specs = training_specs() + kinect_specs(args.kinect)
    clip_names = [c[0] for c in CLIPS]
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        feats, labels, groups, frames = [], [], [], []
        for i, spec in enumerate(specs):
            path = cache / f"{Path(spec.clip.clip).stem}-{spec.key()}.npz"
            if not path.exists():
                generate(spec.clip, motion_dir, path, sensor=spec.sensor)
            rec = load_recording(path)
            if isinstance(spec, KinectSpec):
                rec = spec.as_seen(rec)
            f, y, n = recording_features(rec, agex_params, args.work_width)
            feats.append(f)
            labels.append(y)
            groups.append(np.full(len(y), clip_names.index(spec.clip.clip)))
            frames.append(n + 100_000 * i)  # frame numbers unique over all recordings
            clip = spec.clip
            print(
                f"[{i + 1}/{len(specs)}] {clip.clip} {clip.start_s:.2f}+{clip.duration_s:.2f} s "
                f"{spec.sensor.width}x{spec.sensor.height}: {len(y)} extrema "
                f"({time.perf_counter() - started:.0f} s)",
                flush=True,
            )
    x, y, g = np.concatenate(feats), np.concatenate(labels), np.concatenate(groups)
    n = np.concatenate(frames)
    counts = {c: int(np.count_nonzero(y == i)) for i, c in enumerate(detect.CLASSES)}
    print(f"training on {len(y)} extrema: {counts}", flush=True)
    thresholds, cross = choose_thresholds(x, y, g, n)
    print(f"thresholds {thresholds}; leave-clips-out per extremum {cross}", flush=True)
    trees = train_forest(x, y)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model_path = out / detect.DEFAULT_MODEL.name
    trees.save(str(model_path))
    meta = {
        "feature_version": detect.FEATURE_VERSION,
        "n_features": detect.N_FEATURES,
        "classes": list(detect.CLASSES),
        "agex": asdict(agex_params),
        "min_score": thresholds,
        "forest": FOREST,
        "training": {
            "command": " ".join(["python -m tracker.bench.detect_train", *trial]),
            "recordings": len(specs),
            "extrema": counts,
            "clips": clip_names,
            "specs_sha1": hashlib.sha1("".join(s.key() for s in specs).encode()).hexdigest(),
            "leave_clips_out": cross,
        },
    }
    (out / "detector.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {model_path} ({model_path.stat().st_size / 1e6:.2f} MB) "
          f"in {time.perf_counter() - started:.0f} s", flush=True)
    if not args.no_eval:
        model = detect.Detector.load(model_path)
        recs = [load_recording(p) for p in sorted(HELD_OUT_DIR.glob("*.npz"))]
        scores = detect.evaluate_detector(recs, model)
        for label in detect.LABELS:
            s = scores[label]
            print(f"held out {label}: precision {s['precision']:.3f} recall {s['recall']:.3f} "
                  f"({s['detections']} detections, {s['visible']} visible)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
