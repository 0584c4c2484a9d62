"""`python -m tracker.bench.quality`: the tracking quality users notice, measured.

- confidence calibration: how often joints with a given confidence are within 10 cm;
- jitter and lag per smoothing strength: joint speed of a subject standing still (mm/frame) and
  the delay of the wrists on the bundled reach (frames);
- left/right flips per recording (tracker.evaluate.flips): the bundled ones, a generated turn-around and a
  side-on walk;
- camera set-ups: the estimated height, tilt and roll against the generated truth, and P@10cm of
  short tracks with the default tracker and with the set-up used (image turned upright).

Every recording is tracked once, with smoothing off, and cached by its content and the
parameters; the smoothing strengths are applied to the stored joints afterwards (the filter is
causal and outside the tracker, so this is what tracking with that strength writes). Writes
quality.json and quality.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.bench.setups import still_recording
from tracker.bench.synth import ClipSpec, Scene, generate
from tracker.evaluate.flips import count_flips
from tracker.evaluate.joints import THRESHOLD_MM
from tracker.evidence.confidence import JointEvidence, confidence_from, confirmed_joints, joint_evidence
from tracker.io.recording import (
    JOINT_NAMES,
    Intrinsics,
    Recording,
    gt_in_vocabulary,
    load_recording,
    save_recording,
)
from tracker.io.results import TrackResult
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.observe.camera_setup import CameraSetup, estimate_setup, turned_recording
from tracker.params import TrackerParams
from tracker.smoothing import smooth_joints
from tracker.track import track_frames, track_with_setup

REPO = Path(__file__).resolve().parents[2]
BUNDLED = ("walk", "jumps", "reach")
STRENGTHS = (0.0, 0.25, 0.5, 0.75, 1.0)
HIGH = 0.8  # the confidence users are told to trust
SETTLE_FRAMES = 5  # frames after the automatic start left out of jitter and lag
MAX_LAG = 12  # frames of delay searched
SUBJECT = BodyShape.for_height(1.72)
TURN = ClipSpec(
    "mb_01_01_playground_jumps_first2000.bvh", start_s=7.5, duration_s=4.0, seed=11, amplitude=False,
    scene=Scene(subject_distance_m=3.2, wall_distance_m=4.8, camera_height_m=1.0, camera_tilt_deg=0.0,
                heading_deg=-125.0, subject_shape=SUBJECT),
)  # fmt: skip
"""Faces the camera, then turns round to face away (CMU 01_01 from 7.5 s)."""
SIDE = ClipSpec(
    "mb_12_03_walk.bvh", start_s=0.5, duration_s=3.0, seed=12, amplitude=False,
    scene=Scene(subject_distance_m=3.4, wall_distance_m=4.9, camera_height_m=1.0, camera_tilt_deg=0.0,
                heading_deg=90.0, max_travel_m=0.8, subject_shape=SUBJECT),
)  # fmt: skip
"""Walks side-on to the camera: the legs cross in the image every step."""
GENERATED = {"turn": TURN, "side": SIDE}


@dataclass(frozen=True)
class Setup:
    """One camera set-up: where the camera is and how it is turned."""

    name: str
    height_m: float
    tilt_deg: float
    turns: int  # quarter turns clockwise about the optical axis (1: portrait)
    distance_m: float

    def scene(self) -> Scene:
        return Scene(camera_height_m=self.height_m, camera_tilt_deg=self.tilt_deg,
                     subject_distance_m=self.distance_m, wall_distance_m=self.distance_m + 1.6,
                     max_travel_m=0.6, subject_shape=SUBJECT)  # fmt: skip


SETUPS = (
    Setup("level, 1.0 m", 1.0, 0.0, 0, 3.3),
    Setup("low, 0.5 m, tilted up 5 deg", 0.5, -5.0, 0, 3.5),
    Setup("1.8 m, tilted down 15 deg", 1.8, 15.0, 0, 3.0),
    Setup("2.5 m, tilted down 30 deg", 2.5, 30.0, 0, 2.8),
    Setup("portrait, 1.0 m", 1.0, 0.0, 1, 3.0),
    Setup("portrait, 2.0 m, tilted down 20 deg", 2.0, 20.0, 1, 3.0),
)
SETUP_CLIP = ("daz_14_08_first1500.bvh", 1.0)  # the bundled reach's clip and start
AWARE_TILT_DEG = 20.0  # beyond this tilt (or turned) the set-up-aware track is run as well


def _key(path: Path, params: TrackerParams, extra: str = "") -> str:
    digest = hashlib.sha1(path.read_bytes())
    digest.update((params.to_json() + extra).encode())
    return digest.hexdigest()[:12]


CACHE_FORMAT = "2"  # bump when what `tracked` stores changes


def tracked(rec: Recording, params: TrackerParams, cache: Path, name: str) -> dict[str, np.ndarray]:
    """Track `rec` once (cached). Kept per frame: joints, state, status, the tracker's confidence,
    and what confidence is computed from (rendered depth, residual, posed vertices, body,
    confirmed detections), so the calibration can be redone without tracking again."""
    path = cache / f"{name}-{_key(rec.path, params, CACHE_FORMAT)}.npz"
    if path.exists():
        with np.load(path) as f:
            return dict(f)
    n, k = len(rec), rec.intrinsics
    if params.likelihood.downsample > 1:  # the rendered images are the likelihood's size
        k = k.scaled(1.0 / params.likelihood.downsample)
    h, w = k.height, k.width
    out = {"joints": np.full((n, 16, 3), np.nan, np.float32), "state": np.full((n, 45), np.nan, np.float32),
           "confidence": np.zeros((n, 16), np.float32), "confirmed": np.zeros((n, 16), bool),
           "status": np.empty(n, "<U10"), "shape": np.empty(n, "<U2000"), "seconds": np.zeros(n),
           "rendered": np.zeros((n, h, w), np.float16), "residual": np.full((n, h, w), np.nan, np.float16),
           "intrinsics": rec.intrinsics.as_array(),
           "size": np.array([rec.intrinsics.width, rec.intrinsics.height])}  # fmt: skip
    vertices: list[np.ndarray] = []
    for i, (r, dt) in enumerate(track_frames(rec, params)):
        e, d = r.estimate, r.diagnostics
        out["joints"][i], out["state"][i], out["confidence"][i] = e.joints, e.state, e.joint_confidence
        out["status"][i], out["shape"][i], out["seconds"][i] = e.status, e.body_shape.to_json(), dt
        vertices.append(np.zeros((0, 3), np.float32) if d.vertices is None else d.vertices)
        if r.has_estimate:
            out["rendered"][i], out["residual"][i] = d.rendered, d.residual
            out["confirmed"][i] = confirmed_joints(d.outcomes)
        print(f"  {name} frame {i + 1}/{n} {e.status} {dt:.1f} s", flush=True)
    most = max(len(v) for v in vertices)
    out["vertices"] = np.stack([np.pad(v, ((0, most - len(v)), (0, 0)), constant_values=np.nan)
                                for v in vertices])  # fmt: skip
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    return out


def evidence(t: dict[str, np.ndarray]) -> JointEvidence:
    """Per frame and joint (T, 16) evidence (confidence.joint_evidence), recomputed from what
    `tracked` stored; nothing seen without an estimate."""
    n = len(t["joints"])
    out = JointEvidence(np.zeros((n, 16)), np.zeros((n, 16)), np.full((n, 16), np.nan), np.zeros((n, 16)))
    intrinsics = Intrinsics(*(float(v) for v in t["intrinsics"]), *(int(v) for v in t["size"]))
    for i in np.flatnonzero(np.isfinite(t["state"]).all(axis=1)):
        mesh = BodyModel(BodyShape.from_json(str(t["shape"][i]))).tracking_mesh
        ev = joint_evidence(mesh, t["vertices"][i, : mesh.n_vertices], t["rendered"][i].astype(np.float32),
                            t["residual"][i].astype(np.float32), intrinsics)  # fmt: skip
        for key in ("visible", "seen", "offset", "missing"):
            getattr(out, key)[i] = getattr(ev, key)
    return out


def confidence_of(t: dict[str, np.ndarray]) -> np.ndarray:
    """(T, 16) confidence from the stored evidence with the current calibration; 0 without an estimate."""
    conf = confidence_from(evidence(t), t["confirmed"], (t["status"] == "lost")[:, None])
    return np.where(np.isfinite(t["joints"]).all(axis=-1), conf, 0.0)


def errors_mm(joints: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(T, 16) 3-D error in mm, NaN where either is missing."""
    return np.linalg.norm(joints.astype(np.float64) - truth, axis=-1) * 1000.0


def p_at_10cm(joints: np.ndarray, truth: np.ndarray) -> float:
    """P@10cm as `evaluate` scores it: joints with truth but no estimate count as misses."""
    has = np.isfinite(truth).all(axis=-1)
    err = errors_mm(joints, truth)
    return float(((err <= THRESHOLD_MM) & has).sum() / max(int(has.sum()), 1))


def calibration(runs: dict[str, tuple[dict, np.ndarray]]) -> dict:
    """Share within 10 cm per confidence bin and for confidence >= HIGH, over all runs and each."""
    edges = (0.0, 0.2, 0.4, 0.6, HIGH, 1.0001)

    def table(items: list[tuple[np.ndarray, np.ndarray]]) -> dict:
        conf = np.concatenate([c[np.isfinite(e)] for c, e in items])
        ok = np.concatenate([e[np.isfinite(e)] <= THRESHOLD_MM for _, e in items])
        bins = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (conf >= lo) & (conf < hi)
            bins.append({"from": lo, "to": min(hi, 1.0), "joint_frames": int(m.sum()),
                         "within_10cm": float(ok[m].mean()) if m.any() else None})  # fmt: skip
        high = conf >= HIGH
        return {"bins": bins, "high_share_of_joints": float(high.mean()),
                "high_within_10cm": float(ok[high].mean()) if high.any() else None,
                "all_within_10cm": float(ok.mean()), "joint_frames": int(len(ok))}

    items = {name: (confidence_of(t), errors_mm(t["joints"], gt)) for name, (t, gt) in runs.items()}
    return {"all": table(list(items.values())), "per_recording": {k: table([v]) for k, v in items.items()}}


def delay_frames(estimate: np.ndarray, reference: np.ndarray, max_lag: int = MAX_LAG) -> float:
    """Frames by which `estimate` (T, J, 3) trails `reference`: the shift of the reference (from
    -max_lag to max_lag frames) that matches it best in the least-squares sense, refined between
    frames by a parabola through the best shift and its neighbours."""
    lags = np.arange(-max_lag, max_lag + 1)
    n = len(reference)
    cost = []
    for lag in lags:
        d = estimate[max_lag: n - max_lag] - reference[max_lag - lag: n - max_lag - lag]
        cost.append(float(np.nanmean(np.sum(d * d, axis=-1))))
    c = np.array(cost)
    k = int(np.argmin(c))
    if 0 < k < len(c) - 1:
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        return float(lags[k] + (0.5 * (c[k - 1] - c[k + 1]) / den if den > 0 else 0.0))
    return float(lags[k])


def jitter_mm(joints: np.ndarray) -> float:
    """Mean joint speed in mm/frame over frames after the start settles."""
    step = np.linalg.norm(np.diff(joints[SETTLE_FRAMES:].astype(np.float64), axis=0), axis=-1)
    return float(np.nanmean(step) * 1000.0)


def smoothing_table(still: dict, reach: dict, reach_gt: np.ndarray,
                    bundled: dict[str, tuple[dict, np.ndarray]], fps: float) -> list[dict]:  # fmt: skip
    """Jitter, wrist delay and accuracy for each strength, from the stored raw joints. The delay
    is measured behind the tracker's own raw wrists (what the filter adds) and behind the truth."""
    wrists = [JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")]
    raw, truth = reach["joints"][SETTLE_FRAMES:, wrists], reach_gt[SETTLE_FRAMES:, wrists]
    rows = []
    for s in STRENGTHS:
        def smooth(t: dict, s: float = s) -> np.ndarray:
            return smooth_joints(t["joints"], np.arange(len(t["joints"])) / fps, s)

        r = smooth(reach)[SETTLE_FRAMES:, wrists]
        rows.append({
            "strength": s,
            "jitter_mm_per_frame": jitter_mm(smooth(still)),
            "wrist_delay_frames": delay_frames(r, raw),
            "wrist_delay_vs_truth_frames": delay_frames(r, truth),
            "p_at_10cm_bundled": float(np.mean([p_at_10cm(smooth(t), gt) for t, gt in bundled.values()])),
            "p_at_10cm_reach_wrists": p_at_10cm(r, truth),
        })  # fmt: skip
    return rows


def setup_row(setup: Setup, rec: Recording, params: TrackerParams, cache: Path) -> dict:
    """Estimated set-up against the truth, and P@10cm of the default track and, where the set-up
    changes what the tracker is given (a turned or strongly tilted camera), the set-up-aware one."""
    found = estimate_setup(rec)
    truth = gt_in_vocabulary(rec)
    row: dict = {"setup": setup.name, "height_m": setup.height_m, "tilt_deg": setup.tilt_deg,
                 "roll_deg": 90.0 * setup.turns, "frames": len(rec)}  # fmt: skip
    if found is not None:
        row.update(est_height_m=found.height_m, est_tilt_deg=found.tilt_deg, est_roll_deg=found.roll_deg)
    plain = tracked(rec, params, cache, f"setup{SETUPS.index(setup)}")
    row["p_at_10cm_default"] = p_at_10cm(plain["joints"], truth)
    row["lost_frames_default"] = int((plain["status"] == "lost").sum())
    if found is not None and (found.quarter_turns or abs(found.tilt_deg) > AWARE_TILT_DEG):
        aware = _tracked_with_setup(rec, params, found, cache, f"setup{SETUPS.index(setup)}-aware")
        row["p_at_10cm_with_setup"] = p_at_10cm(aware.joints, truth)
        row["lost_frames_with_setup"] = int((aware.extras["status"] == "lost").sum())
    return row


def _tracked_with_setup(rec: Recording, params: TrackerParams, found: CameraSetup, cache: Path,
                        name: str) -> TrackResult:  # fmt: skip
    path = cache / f"{name}-{_key(rec.path, params, str(found.floor_plane))}.npz"
    if path.exists():
        with np.load(path) as f:
            return TrackResult(joints=f["joints"], frame_seconds=f["seconds"], state=f["state"],
                               log_likelihood=f["log_likelihood"], params=params.to_json(),
                               extras={"status": f["status"]})  # fmt: skip
    result = track_with_setup(rec, params, found)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, joints=result.joints, seconds=result.frame_seconds, state=result.state,
             log_likelihood=result.log_likelihood, status=result.extras["status"])  # fmt: skip
    return result


def _generated(out: Path, motion_dir: Path, still_frames: int, setup_frames: int) -> dict[str, Path]:
    """Make (once) the recordings the bundled ones lack: standing still, turning round, set-ups."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {"still": out / f"still-{still_frames}.npz", **{k: out / f"{k}.npz" for k in GENERATED}}
    if not paths["still"].exists():
        scene = Scene(camera_height_m=1.0, camera_tilt_deg=0.0, subject_distance_m=3.4, wall_distance_m=4.9,
                      subject_shape=SUBJECT)  # fmt: skip
        still_recording(paths["still"], scene, still_frames, seed=5)
    for k, spec in GENERATED.items():
        if not paths[k].exists():
            generate(spec, motion_dir, paths[k])
    for i, s in enumerate(SETUPS):
        path = paths[f"setup{i}"] = out / f"setup{i}-{setup_frames}.npz"
        if path.exists():
            continue
        spec = ClipSpec(SETUP_CLIP[0], start_s=SETUP_CLIP[1], duration_s=setup_frames / 25.0, scene=s.scene(),
                        seed=20 + i, amplitude=False)  # fmt: skip
        generate(spec, motion_dir, path)
        if s.turns:
            r = turned_recording(load_recording(path), s.turns)
            save_recording(path, depth=r.depth, intrinsics=r.intrinsics.as_array(), timestamps=r.timestamps,
                           meta={**r.meta, "quarter_turns": s.turns}, gt_joints=r.gt_joints,
                           gt_joint_names=np.array(r.gt_joint_names))  # fmt: skip
    return paths


PARTS = ("confidence", "smoothing", "flips", "setups")


def run_quality_bench(out_dir: Path, motion_dir: Path, params: TrackerParams, still_frames: int = 40,
                      setup_frames: int = 20, parts: tuple[str, ...] = PARTS,
                      docs: DocsTarget | None = None) -> dict:  # fmt: skip
    """Generate what is missing, track everything once, measure; write quality.json and .md (and
    with `docs` the tables into the "quality" section of that benchmarks file)."""
    params = replace(params, smoothing=0.0)
    cache = out_dir / "cache"
    made = _generated(out_dir / "recordings", motion_dir, still_frames, setup_frames)
    runs: dict[str, tuple[dict, np.ndarray]] = {}
    names = [*BUNDLED, *GENERATED] if {"confidence", "flips", "smoothing"} & set(parts) else []
    for name in names:
        rec = load_recording(REPO / "recordings" / f"{name}.npz" if name in BUNDLED else made[name])
        runs[name] = (tracked(rec, params, cache, name), gt_in_vocabulary(rec).astype(np.float64))
    report: dict = {"params": params.to_dict(),
                    "recordings": {k: {"frames": len(t["joints"]), "p_at_10cm": p_at_10cm(t["joints"], gt)}
                                   for k, (t, gt) in runs.items()}}  # fmt: skip
    if "confidence" in parts:
        report["confidence"] = calibration(runs)
    if "flips" in parts:
        report["flips"] = {k: {"frames": len(t["joints"]), **count_flips(t["joints"], gt)}
                           for k, (t, gt) in runs.items()}  # fmt: skip
    if "smoothing" in parts:
        still_rec = load_recording(made["still"])
        still = tracked(still_rec, params, cache, "still")
        still_p = p_at_10cm(still["joints"], gt_in_vocabulary(still_rec))
        report["still"] = {"frames": len(still_rec), "p_at_10cm": still_p}
        bundled = {k: v for k, v in runs.items() if k in BUNDLED}
        report["smoothing"] = smoothing_table(still, runs["reach"][0], runs["reach"][1], bundled, 25.0)
    if "setups" in parts:
        report["setups"] = [setup_row(s, load_recording(made[f"setup{i}"]), params, cache)
                            for i, s in enumerate(SETUPS)]  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "quality.json").write_text(json.dumps(report, indent=1))
    (out_dir / "quality.md").write_text(markdown(report))
    if docs is not None:
        docs.write("quality", markdown(report))
    return report


def _f(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown(report: dict) -> str:
    """The report's tables, as docs/benchmarks.md holds them."""
    out = []
    if "confidence" in report:
        c = report["confidence"]
        out += ["| confidence | joint-frames | within 10 cm |", "| --- | ---: | ---: |"]
        out += [f"| {b['from']:.1f}-{b['to']:.1f} | {b['joint_frames']} | {_f(b['within_10cm'], '.3f')} |"
                for b in c["all"]["bins"]]  # fmt: skip
        out += ["", f"| recording | joints >= {HIGH} | of those within 10 cm | all joints within 10 cm |",
                "| --- | ---: | ---: | ---: |"]
        for name, t in [*c["per_recording"].items(), ("**all**", c["all"])]:
            out.append(f"| {name} | {t['high_share_of_joints']:.3f} | {_f(t['high_within_10cm'], '.3f')} | "
                       f"{t['all_within_10cm']:.3f} |")
        out.append("")
    if "smoothing" in report:
        out += ["| strength | jitter standing still (mm/frame) | wrist delay behind raw (frames) | "
                "wrist delay behind truth (frames) | P@10cm bundled | P@10cm reach wrists |",
                "| ---: | ---: | ---: | ---: | ---: | ---: |"]
        for r in report["smoothing"]:
            out.append(f"| {r['strength']:.2f} | {r['jitter_mm_per_frame']:.2f} | "
                       f"{r['wrist_delay_frames']:.2f} | {r['wrist_delay_vs_truth_frames']:.2f} | "
                       f"{r['p_at_10cm_bundled']:.3f} | {r['p_at_10cm_reach_wrists']:.3f} |")
        out.append("")
    if "flips" in report:
        out += ["| recording | frames | P@10cm | body flipped | arms flipped | legs flipped |",
                "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for k, v in report["flips"].items():
            p = report["recordings"][k]["p_at_10cm"]
            out.append(f"| {k} | {v['frames']} | {p:.3f} | {v['body']} | {v['arms']} | {v['legs']} |")
        out.append("")
    if "setups" in report:
        out += ["| set-up | height (m): true / estimated | tilt (deg) | roll (deg) | P@10cm default "
                "(lost frames) | P@10cm with set-up (lost frames) |",
                "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for r in report["setups"]:
            aware = "-" if "p_at_10cm_with_setup" not in r else (
                f"{r['p_at_10cm_with_setup']:.3f} ({r['lost_frames_with_setup']})")
            out.append(f"| {r['setup']} | {r['height_m']:.2f} / {_f(r.get('est_height_m'), '.3f')} | "
                       f"{r['tilt_deg']:.0f} / {_f(r.get('est_tilt_deg'), '.2f')} | "
                       f"{r['roll_deg']:.0f} / {_f(r.get('est_roll_deg'), '.2f')} | "
                       f"{r['p_at_10cm_default']:.3f} ({r['lost_frames_default']}) | {aware} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m tracker.bench.quality",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument("--out-dir", default=str(REPO / "bench_results" / "quality"))
    parser.add_argument("--motion-dir", default=str(REPO.parent / "shared" / "motion"))
    parser.add_argument("--params", help="tracker parameter JSON")
    parser.add_argument("--still-frames", type=int, default=40)
    parser.add_argument("--setup-frames", type=int, default=20)
    parser.add_argument("--only", action="append", choices=PARTS)
    args = parser.parse_args(argv)
    params = TrackerParams.from_json(Path(args.params).read_text()) if args.params else TrackerParams()
    report = run_quality_bench(Path(args.out_dir), Path(args.motion_dir), params, args.still_frames,
                               args.setup_frames, tuple(args.only or PARTS))
    print(markdown(report))


if __name__ == "__main__":
    main()
