"""`python -m tracker bench speed`: where the time goes, and what each speed lever buys and costs.

Two parts, each measured side by side in one run so that a busy machine slows every case alike:

- renderer variants: hypotheses/s of one-at-a-time drawing (the naive baseline), batched
  whole-body drawing, and batched drawing of only the parts a search step moves (forearm, arm);
- tracker configurations: end-to-end frames/s (wall clock and CPU seconds per frame), median
  milliseconds per stage, hypotheses per frame, and P@10cm, on the first frames of recordings,
  so that a speed gain that costs accuracy shows.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from tracker.bench_render import WINDOW_S, _camera, _window
from tracker.body import DOFS, BodyModel, descendants, dof_index
from tracker.evaluate import evaluate
from tracker.params import TrackerParams
from tracker.recording import Recording, load_recording
from tracker.render import ErrorModel
from tracker.render_gl import GLDepthRenderer
from tracker.track import STAGES, track_recording

CONFIGS: dict[str, dict] = {
    "combined (default)": {},
    "combined, whole body redrawn": {"draw_moving_only": False},
    "model-based only": {"evidence": {"use": False}},
    "combined, half-resolution likelihood": {"likelihood": {"downsample": 2}},
    "combined, 2 passes": {"search": {"max_passes": 2}},
}


def renderer_rates(seconds: float = 4.0, batch: int = 48) -> list[dict]:
    """Hypotheses/s of each renderer variant at 176 x 144, taking turns window by window."""
    body = BodyModel()
    camera = _camera(176, 144)
    base = body.standing_state((0.0, 0.0, 2.5))
    rng = np.random.default_rng(0)
    renderer = GLDepthRenderer(camera, ErrorModel(truncation_m=0.1), batch=256)
    renderer.set_mesh(body.tracking_mesh)
    renderer.set_observation(renderer.render_depth(body.skin_matrices(base[None]))[0])
    base_skin = body.skin_matrices(base[None])[0]

    def pool(dofs: list[int]) -> np.ndarray:
        states = np.repeat(base[None], 1024, axis=0)
        states[:, dofs] += rng.normal(0.0, 0.3, (1024, len(dofs)))
        return body.skin_matrices(states).astype(np.float32)

    arm_parts = descendants(DOFS[dof_index("l_shoulder.rx")].part)
    forearm_parts = descendants(DOFS[dof_index("l_elbow.flex")].part)

    def dofs_of(parts: frozenset[int]) -> list[int]:
        return [d for d, dof in enumerate(DOFS) if dof.part in parts]

    whole = pool(list(range(6, len(DOFS))))
    cases = [
        ("naive, whole body", 1, renderer.errors_naive, whole),
        (f"batch {batch}, whole body", batch, renderer.errors, whole),
        (f"batch {batch}, only the arm drawn", batch,
         lambda m: renderer.errors_moving(m, base_skin, arm_parts), pool(dofs_of(arm_parts))),
        (f"batch {batch}, only the forearm drawn", batch,
         lambda m: renderer.errors_moving(m, base_skin, forearm_parts), pool(dofs_of(forearm_parts))),
    ]
    for _, n, score, p in cases:
        score(p[:n])  # warm up
    rounds = max(1, round(seconds / WINDOW_S))
    rates = np.array([[_window(score, p, n, r * n) for _, n, score, p in cases] for r in range(rounds)])
    renderer.close()
    best = rates.max(axis=0)
    return [{"variant": name, "batch": n, "hypotheses_per_s": round(float(b), 1),
             "speedup_vs_naive": round(float(b / best[0]), 2)}
            for (name, n, _, _), b in zip(cases, best, strict=True)]


def _first(rec: Recording, frames: int) -> Recording:
    n = min(frames, len(rec))
    return dataclasses.replace(
        rec, depth=rec.depth[:n], timestamps=rec.timestamps[:n], amplitude=None,
        gt_joints=None if rec.gt_joints is None else rec.gt_joints[:n],
    )


def tracker_rates(recordings: dict[str, Recording], params: TrackerParams,
                  configs: dict[str, dict] = CONFIGS) -> list[dict]:
    """Each configuration on each recording; rows with speed, stage times and accuracy."""
    rows = []
    base = params.to_dict()
    for name, change in configs.items():
        p = TrackerParams.from_dict(_merged(base, change))
        for rec_name, rec in recordings.items():
            wall, cpu = time.perf_counter(), time.process_time()
            result = track_recording(rec, p)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            m = evaluate(result, rec)
            steady = slice(1, None)  # the first frame is the automatic start
            hyp = result.extras["hypotheses"][steady]
            stage_ms = {k: round(1000 * float(np.median(result.extras[f"seconds_{k}"][steady])), 1)
                        for k in STAGES}
            row = {
                "config": name, "recording": rec_name, "frames": len(rec),
                "fps": len(rec) / wall, "cpu_seconds_per_frame": cpu / len(rec),
                "median_stage_ms": stage_ms,
                "hypotheses_per_frame": float(hyp.mean()),
                "hypotheses_per_s": float(hyp.sum() / result.extras["seconds_search"][steady].sum()),
                "p_at_10cm": m["p_at_10cm"], "mean_error_mm": m["mean_error_mm"],
            }
            rows.append(row)
            print(f"{name:<38} {rec_name:<8} {row['fps']:5.2f} frames/s  {row['cpu_seconds_per_frame']:5.2f} "
                  f"CPU s/frame  {row['hypotheses_per_frame']:6.0f} hyp/frame  P@10cm {row['p_at_10cm']:.3f}",
                  flush=True)
    return rows


def _merged(base: dict, change: dict) -> dict:
    out = dict(base)
    for key, value in change.items():
        out[key] = _merged(base[key], value) if isinstance(value, dict) else value
    return out


def run_speed_bench(out_dir: Path, params: TrackerParams, frames: int = 20,
                    recordings: list[Path] | None = None, seconds: float = 4.0) -> dict:
    """Both parts; prints tables, writes speed.json and speed.md into `out_dir`."""
    repo = Path(__file__).resolve().parents[1]
    paths = recordings or sorted((repo / "recordings").glob("*.npz"))
    recs = {p.stem: _first(load_recording(p), frames) for p in paths}
    print("renderer variants, 176 x 144 (best window of each, taking turns):")
    render = renderer_rates(seconds)
    for r in render:
        print(f"  {r['variant']:<36} {r['hypotheses_per_s']:8.0f} hyp/s  {r['speedup_vs_naive']:5.2f}x naive")
    print(f"tracker configurations, first {frames} frames of each recording:")
    rows = tracker_rates(recs, params)
    report = {"renderer": render, "tracker": rows, "frames_per_recording": frames,
              "params": params.to_dict()}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "speed.json").write_text(json.dumps(report, indent=1))
    (out_dir / "speed.md").write_text(markdown(report))
    return report


def markdown(report: dict) -> str:
    """The two tables; tracker rows averaged over the recordings of each configuration."""
    lines = ["| renderer variant (176 x 144) | hypotheses/s | vs naive |", "| --- | ---: | ---: |"]
    lines += [f"| {r['variant']} | {r['hypotheses_per_s']:.0f} | {r['speedup_vs_naive']:.2f}x |"
              for r in report["renderer"]]
    lines += ["", "| tracker configuration | frames/s | CPU s/frame | search ms | evidence ms | "
              "hypotheses/frame | P@10cm | mean mm |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    by_config: dict[str, list[dict]] = {}
    for row in report["tracker"]:
        by_config.setdefault(row["config"], []).append(row)
    for name, rows in by_config.items():
        frames = sum(r["frames"] for r in rows)

        def mean(key: str, rows: list[dict] = rows, frames: int = frames) -> float:
            return sum(r[key] * r["frames"] for r in rows) / frames

        def stage(key: str, rows: list[dict] = rows) -> float:
            return float(np.mean([r["median_stage_ms"][key] for r in rows]))

        lines.append(f"| {name} | {mean('fps'):.2f} | {mean('cpu_seconds_per_frame'):.2f} | "
                     f"{stage('search'):.0f} | {stage('evidence'):.0f} | "
                     f"{mean('hypotheses_per_frame'):.0f} | "
                     f"{mean('p_at_10cm'):.3f} | {mean('mean_error_mm'):.1f} |")
    return "\n".join(lines) + "\n"
