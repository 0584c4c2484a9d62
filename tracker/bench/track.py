"""`python -m tracker bench track`: accuracy and speed on every motion clip.

Each clip becomes a synthetic recording of a body that is not the tracker's default (8% taller,
slimmer limbs), so the automatic body fit is part of what is measured. Recordings are cached
by their specification; results go to JSON and a Markdown table. `--compare` runs every
recording model-based and combined side by side and plots the hardest one's per-frame error.
`--noise-seeds K` renders each clip K times with another realisation of the sensor's noise: the
hill climber turns a few pixels' difference into a point of P@10cm, so one run per recording
cannot tell two trackers apart there, the mean over several can.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np

from tracker.bench.bvh import load_motion
from tracker.bench.report import DocsTarget
from tracker.bench.synth import ClipSpec, Scene, generate
from tracker.evaluate.joints import evaluate
from tracker.io.recording import gt_in_vocabulary, load_recording
from tracker.model.shape import BodyShape
from tracker.params import TrackerParams
from tracker.result import STAGES
from tracker.track import track_recording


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


def _track_one(rec, params: TrackerParams) -> dict:
    """Track and score one recording; the row of the table plus per-frame errors for plots."""
    started = time.perf_counter()
    result = track_recording(rec, params)
    wall = time.perf_counter() - started
    m = evaluate(result, rec)
    error = np.linalg.norm(result.joints - gt_in_vocabulary(rec), axis=-1) * 1000.0  # (T, 16) mm
    return {
        "p_at_10cm": m["p_at_10cm"],
        "mean_error_mm": m["mean_error_mm"],
        "fps": m["fps"],
        "hypotheses_per_frame": float(result.extras["hypotheses"].mean()),
        "accepted_per_frame": float(result.extras["detections_accepted"].mean()),
        "median_stage_ms": {k: 1000 * float(np.median(result.extras[f"seconds_{k}"])) for k in STAGES},
        "wall_seconds": wall,
        "per_joint_mm": {k: v["mean_error_mm"] for k, v in m["per_joint"].items()},
        "per_frame_mean_mm": [None if not np.isfinite(e) else round(float(e), 1)
                              for e in np.nanmean(np.where(np.isfinite(error), error, np.nan), axis=1)],
        "per_frame_worst_mm": [None if not np.isfinite(e) else round(float(e), 1)
                               for e in np.nanmax(np.where(np.isfinite(error), error, np.nan), axis=1)],
    }


def joint_speed(rec) -> float:
    """Mean speed of the true joints (m/s): how fast the recording's motion is."""
    gt = gt_in_vocabulary(rec).astype(np.float64)
    step = np.linalg.norm(np.diff(gt, axis=0), axis=-1)
    return float(np.nanmean(step) * rec.fps)


def variants(params: TrackerParams, compare: bool) -> dict[str, TrackerParams]:
    """The trackers to run: the given one, or model-based (no detections used) and combined."""
    if not compare:
        return {"tracker": params}
    return {"model_based": params.replace_path("evidence.use", False),
            "combined": params.replace_path("evidence.use", True)}


def noise_variant(spec: ClipSpec, k: int) -> ClipSpec:
    """The clip's k-th rendering: the same motion, scene and subject, the sensor's noise drawn
    from another seed (k = 0 is the clip as it is)."""
    return spec if k == 0 else replace(spec, seed=spec.seed + 1000 * k)


def run_track_bench(motion_dir: Path, out_dir: Path, params: TrackerParams, seconds: float = 4.0,
                    clips: list[str] | None = None, compare: bool = False, noise_seeds: int = 1,
                    docs: DocsTarget | None = None) -> dict:
    """Generate (or reuse) each clip's recording, track it, evaluate it; write JSON and Markdown.
    With `compare`, each recording is tracked model-based and combined, and the per-frame error
    of the recording model-based does worst on is plotted. With `noise_seeds` > 1, each clip is
    rendered and tracked that many times, each with its own noise (see `noise_variant`). With
    `docs`, the finished table replaces its section of that benchmarks file (`docs_section`)."""
    if noise_seeds < 1:
        raise ValueError(f"noise_seeds must be at least 1, not {noise_seeds}")
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = out_dir / "recordings"
    cache.mkdir(exist_ok=True)
    trackers = variants(params, compare)
    rows: list[dict] = []
    report = _write_report(out_dir, rows, trackers, params, compare)
    runs = [(spec, k) for spec in clip_specs(motion_dir, seconds) for k in range(noise_seeds)
            if not clips or Path(spec.clip).stem in clips]
    for clip_spec, k in runs:
        spec = noise_variant(clip_spec, k)
        path = cache / f"{Path(spec.clip).stem}-{_spec_key(spec)}.npz"
        if not path.exists():
            generate(spec, motion_dir, path)
        rec = load_recording(path)
        row = {"recording": Path(spec.clip).stem, "noise": k, "frames": len(rec),
               "joint_speed_m_s": joint_speed(rec)}
        for name, p in trackers.items():
            row[name] = _track_one(rec, p)
        rows.append(row)
        print(f"{_label(row):<36} " + "  ".join(
            f"{name} P@10cm {row[name]['p_at_10cm']:.3f} {row[name]['mean_error_mm']:6.1f} mm "
            f"{row[name]['fps']:.2f} fps" for name in trackers), flush=True)
        report = _write_report(out_dir, rows, trackers, params, compare)  # after each: runs are long
    if compare and rows:
        hardest = min(rows, key=lambda r: r["model_based"]["p_at_10cm"])
        plot_errors(hardest, out_dir / "compare_error.png")
    if docs is not None and rows:
        section = docs_section(rows, compare, params.search.method)
        docs.write(section, _table(rows, report["overall"], compare))
    return report


def merge_compare(out_dir: Path, parts: list[Path], docs: DocsTarget | None = None) -> dict:
    """One comparison from several runs' compare.json (runs split over clips to use more cores):
    rows in clip order, the overall scores, the table and the plot of the hardest recording."""
    reports = [json.loads((Path(d) / "compare.json").read_text()) for d in parts]
    rows = sorted((r for rep in reports for r in rep["rows"]),
                  key=lambda r: (r["recording"], r.get("noise", 0)))
    params = TrackerParams.from_dict(reports[0]["params"])
    out_dir.mkdir(parents=True, exist_ok=True)
    report = _write_report(out_dir, rows, variants(params, True), params, True)
    if rows:
        plot_errors(min(rows, key=lambda r: r["model_based"]["p_at_10cm"]), out_dir / "compare_error.png")
    if docs is not None and rows:
        docs.write(docs_section(rows, True, params.search.method), _table(rows, report["overall"], True))
    return report


def docs_section(rows: list[dict], compare: bool, method: str = "climb") -> str:
    """The benchmarks file's section for these rows: one each for the plain run, the comparison,
    and the comparison over several noise renderings, so that one never overwrites another; the
    ICP solver's runs have their own ("track-icp", ...)."""
    if not compare:
        name = "track"
    else:
        name = "compare-noise" if any(r.get("noise", 0) for r in rows) else "compare"
    return name if method == "climb" else f"{name}-{method}"


def _table(rows: list[dict], summary: dict, compare: bool) -> str:
    return compare_table(rows, summary) if compare else markdown_table(rows, summary["tracker"])


def _write_report(out_dir: Path, rows: list[dict], trackers: dict[str, TrackerParams],
                  params: TrackerParams, compare: bool) -> dict:
    """The JSON and Markdown of the rows so far."""
    summary = {name: _overall(rows, name) for name in trackers}
    report = {"subject": asdict(bench_shape()), "params": params.to_dict(), "rows": rows,
              "overall": summary}
    stem = "compare" if compare else "track"
    (out_dir / f"{stem}.json").write_text(json.dumps(report, indent=1))
    (out_dir / f"{stem}.md").write_text(_table(rows, summary, compare))
    return report


def _overall(rows: list[dict], name: str) -> dict:
    frames = sum(r["frames"] for r in rows)
    return {
        "p_at_10cm": sum(r[name]["p_at_10cm"] * r["frames"] for r in rows) / max(frames, 1),
        "mean_error_mm": sum(r[name]["mean_error_mm"] * r["frames"] for r in rows) / max(frames, 1),
        "frames": frames,
    }


def _label(row: dict) -> str:
    """A row's name in tables: the recording, and which noise rendering where not the first."""
    k = row.get("noise", 0)
    return row["recording"] if k == 0 else f"{row['recording']} (noise {k})"


def compare_table(rows: list[dict], summary: dict) -> str:
    """Model-based against combined per recording, as Markdown; with several noise renderings
    of a recording, also each recording's mean over them (`noise_table`)."""
    lines = ["| recording | frames | joint speed (m/s) | P@10cm model-based | P@10cm combined | "
             "mean mm model-based | mean mm combined | frames/s combined | accepted/frame |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        mb, co = r["model_based"], r["combined"]
        lines.append(f"| {_label(r)} | {r['frames']} | {r['joint_speed_m_s']:.2f} | "
                     f"{mb['p_at_10cm']:.3f} | {co['p_at_10cm']:.3f} | {mb['mean_error_mm']:.1f} | "
                     f"{co['mean_error_mm']:.1f} | {co['fps']:.2f} | {co['accepted_per_frame']:.2f} |")
    mb, co = summary["model_based"], summary["combined"]
    lines.append(f"| **all** | {mb['frames']} | | {mb['p_at_10cm']:.3f} | {co['p_at_10cm']:.3f} | "
                 f"{mb['mean_error_mm']:.1f} | {co['mean_error_mm']:.1f} | | |")
    table = "\n".join(lines) + "\n"
    if any(r.get("noise", 0) for r in rows):
        table += "\n" + noise_table(rows)
    return table


def noise_table(rows: list[dict]) -> str:
    """Per recording over its noise renderings: mean P@10cm of each tracker, the range of
    combined minus model-based, and in how many combined is at least as good."""
    lines = ["| recording | renderings | P@10cm model-based (mean) | P@10cm combined (mean) | "
             "combined - model-based (min .. max) | combined >= model-based |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for name in dict.fromkeys(r["recording"] for r in rows):
        mine = [r for r in rows if r["recording"] == name]
        mb = np.array([r["model_based"]["p_at_10cm"] for r in mine])
        co = np.array([r["combined"]["p_at_10cm"] for r in mine])
        diff = co - mb
        lines.append(f"| {name} | {len(mine)} | {mb.mean():.3f} | {co.mean():.3f} | "
                     f"{diff.min():+.3f} .. {diff.max():+.3f} | {int((diff >= 0).sum())} of {len(mine)} |")
    return "\n".join(lines) + "\n"


def plot_errors(row: dict, path: Path, width: int = 900, height: int = 420) -> None:
    """Per-frame worst-joint and mean joint error of both trackers on one recording, as a PNG."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 40, 50
    def values(name: str, key: str) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in row[name][key]], float)

    series = {name: values(name, "per_frame_worst_mm") for name in ("model_based", "combined")}
    means = {name: values(name, "per_frame_mean_mm") for name in ("model_based", "combined")}
    peak = max(np.nanmax(v) for v in (*series.values(), *means.values()) if np.isfinite(v).any())
    top_mm = max(100.0 * np.ceil(peak / 100.0), 200.0)
    n = len(next(iter(series.values())))

    def xy(i: int, mm: float) -> tuple[int, int]:
        x = left + (width - left - right) * i / max(n - 1, 1)
        y = height - bottom - (height - top - bottom) * min(mm, top_mm) / top_mm
        return int(round(x)), int(round(y))

    grey, font = (200, 200, 200), cv2.FONT_HERSHEY_SIMPLEX
    for mm in np.arange(0.0, top_mm + 1, 100.0):
        cv2.line(img, xy(0, mm), xy(n - 1, mm), grey, 1)
        cv2.putText(img, f"{mm:.0f}", (8, xy(0, mm)[1] + 4), font, 0.4, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.line(img, xy(0, 100.0), xy(n - 1, 100.0), (120, 120, 120), 1)  # the P@10cm radius
    colours = {"model_based": (40, 40, 220), "combined": (200, 120, 0)}  # BGR: red, blue
    for name, colour in colours.items():
        for values, thickness in ((series[name], 2), (means[name], 1)):
            pts = [xy(i, v) for i, v in enumerate(values) if np.isfinite(v)]
            if len(pts) > 1:
                cv2.polylines(img, [np.array(pts, np.int32)], False, colour, thickness, cv2.LINE_AA)
    title = (f"{row['recording']}: per-frame joint error (mm), thick = worst joint, thin = mean; "
             "red model-based, blue combined")
    cv2.putText(img, title, (left, 24), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "frame", (width // 2, height - 15), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for i in range(0, n, max(n // 10, 1)):
        cv2.putText(img, str(i), (xy(i, 0)[0] - 8, height - bottom + 18), font, 0.4, (80, 80, 80), 1,
                    cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def markdown_table(rows: list[dict], summary: dict) -> str:
    lines = ["| recording | frames | P@10cm | mean error (mm) | frames/s | hypotheses/frame |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for row in rows:
        r = row["tracker"]
        lines.append(f"| {_label(row)} | {row['frames']} | {r['p_at_10cm']:.3f} | "
                     f"{r['mean_error_mm']:.1f} | {r['fps']:.2f} | {r['hypotheses_per_frame']:.0f} |")
    lines.append(f"| **all** | {summary['frames']} | {summary['p_at_10cm']:.3f} | "
                 f"{summary['mean_error_mm']:.1f} | | |")
    return "\n".join(lines) + "\n"
