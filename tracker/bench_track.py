"""`python -m tracker bench track`: accuracy and speed on every motion clip.

Each clip becomes a synthetic recording of a body that is not the tracker's default (8% taller,
slimmer limbs), so the automatic body fit is part of what is measured. Recordings are cached
by their specification; results go to JSON and a Markdown table.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from tracker.bvh import load_motion
from tracker.evaluate import evaluate
from tracker.params import TrackerParams
from tracker.recording import load_recording
from tracker.shape import BodyShape
from tracker.synth import ClipSpec, Scene, generate
from tracker.track import STAGES, track_recording


def bench_shape() -> BodyShape:
    """The benchmark's subject: 8% taller than the default, limbs 10% slimmer."""
    s = BodyShape().scaled(1.08)
    slim = 0.9
    return replace(
        s,
        upper_arm_girth=s.upper_arm_girth * slim, forearm_girth=s.forearm_girth * slim,
        wrist_girth=s.wrist_girth * slim, thigh_girth=s.thigh_girth * slim,
        knee_girth=s.knee_girth * slim, calf_girth=s.calf_girth * slim,
        ankle_girth=s.ankle_girth * slim,
    )


def clip_specs(motion_dir: Path, seconds: float) -> list[ClipSpec]:
    """One recording per clip: `seconds` long (less for short clips), from 0.5 s in."""
    specs = []
    for i, path in enumerate(sorted(motion_dir.glob("*.bvh"))):
        duration = load_motion(path, fps=25.0).duration
        start = min(0.5, max(duration - seconds, 0.0))
        length = min(seconds, duration - start - 0.04)
        scene = Scene(subject_distance_m=3.6, camera_height_m=1.0, camera_tilt_deg=0.0,
                      wall_distance_m=4.8, max_travel_m=1.4, subject_shape=bench_shape())
        specs.append(ClipSpec(path.name, start_s=start, duration_s=length, scene=scene, seed=100 + i,
                              amplitude=False))
    return specs


def _spec_key(spec: ClipSpec) -> str:
    text = json.dumps(asdict(spec), sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:10]


def run_track_bench(motion_dir: Path, out_dir: Path, params: TrackerParams, seconds: float = 4.0,
                    clips: list[str] | None = None) -> dict:
    """Generate (or reuse) each clip's recording, track it, evaluate it; write JSON and Markdown."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = out_dir / "recordings"
    cache.mkdir(exist_ok=True)
    rows = []
    for spec in clip_specs(motion_dir, seconds):
        if clips and Path(spec.clip).stem not in clips:
            continue
        path = cache / f"{Path(spec.clip).stem}-{_spec_key(spec)}.npz"
        if not path.exists():
            generate(spec, motion_dir, path)
        rec = load_recording(path)
        started = time.perf_counter()
        result = track_recording(rec, params)
        wall = time.perf_counter() - started
        m = evaluate(result, rec)
        rows.append({
            "recording": Path(spec.clip).stem,
            "frames": len(rec),
            "p_at_10cm": m["p_at_10cm"],
            "mean_error_mm": m["mean_error_mm"],
            "fps": m["fps"],
            "hypotheses_per_frame": float(result.extras["hypotheses"].mean()),
            "median_stage_ms": {k: 1000 * float(np.median(result.extras[f"seconds_{k}"])) for k in STAGES},
            "wall_seconds": wall,
            "per_joint_mm": {k: v["mean_error_mm"] for k, v in m["per_joint"].items()},
        })
        r = rows[-1]
        print(f"{r['recording']:<42} P@10cm {r['p_at_10cm']:.3f}  mean {r['mean_error_mm']:6.1f} mm"
              f"  {r['fps']:.2f} frames/s", flush=True)
    total_frames = sum(r["frames"] for r in rows)
    summary = {
        "p_at_10cm": sum(r["p_at_10cm"] * r["frames"] for r in rows) / max(total_frames, 1),
        "mean_error_mm": sum(r["mean_error_mm"] * r["frames"] for r in rows) / max(total_frames, 1),
        "frames": total_frames,
    }
    report = {"subject": asdict(bench_shape()), "params": params.to_dict(), "rows": rows,
              "overall": summary}
    (out_dir / "track.json").write_text(json.dumps(report, indent=1))
    (out_dir / "track.md").write_text(markdown_table(rows, summary))
    return report


def markdown_table(rows: list[dict], summary: dict) -> str:
    lines = ["| recording | frames | P@10cm | mean error (mm) | frames/s | hypotheses/frame |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['recording']} | {r['frames']} | {r['p_at_10cm']:.3f} | "
                     f"{r['mean_error_mm']:.1f} | {r['fps']:.2f} | {r['hypotheses_per_frame']:.0f} |")
    lines.append(f"| **all** | {summary['frames']} | {summary['p_at_10cm']:.3f} | "
                 f"{summary['mean_error_mm']:.1f} | | |")
    return "\n".join(lines) + "\n"
