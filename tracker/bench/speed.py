"""`python -m tracker bench speed`: where the time goes, and what each speed lever buys and costs.

Four parts; the renderer ones take turns window by window so that a busy machine slows
every case alike:

- renderer variants: hypotheses/s of one-at-a-time drawing (the naive baseline), batched
  whole-body drawing, and batched drawing of only the parts a search step moves (forearm, arm),
  each with whole-image tiles and with tiles cropped to what the batch can change;
- scaling: hypotheses/s against image size and the tracking mesh's triangle count;
- the cost of one scoring call, fixed and per hypothesis, and how many calls a tracked frame
  makes (tracker.bench.calls): the floor they set under the search time;
- tracker configurations: end-to-end frames/s (wall clock and CPU seconds per frame), median
  milliseconds per stage, hypotheses per frame, and P@10cm, on the first frames of recordings,
  so that a speed gain that costs accuracy shows.
"""

from __future__ import annotations

import dataclasses
import json
import resource
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from tracker.bench.calls import CALL_SIZES, call_pattern
from tracker.bench.calls import markdown as calls_markdown
from tracker.bench.render import WINDOW_S, _camera, _window
from tracker.bench.report import DocsTarget
from tracker.evaluate.joints import evaluate
from tracker.io.recording import Intrinsics, Recording, load_recording
from tracker.likelihood.gl import GLDepthRenderer
from tracker.likelihood.pool import PooledRenderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.mesh import clear_mesh_cache
from tracker.model.skeleton import DOFS, descendants, dof_index
from tracker.params import TrackerParams
from tracker.result import STAGES
from tracker.track import track_recording

CONFIGS: dict[str, dict] = {
    "ICP solver": {"search": {"method": "icp"}},
    "ICP solver, model-based only": {"search": {"method": "icp"}, "evidence": {"use": False}},
    "ICP solver, 600 points": {"search": {"method": "icp"}, "solver": {"points": 600}},
    "ICP solver, also from the last pose": {"search": {"method": "icp"}, "solver": {"from_last_pose": True}},
    "ICP solver, one render process": {"search": {"method": "icp"}, "render_processes": 1},
    "ICP solver, one frame at a time": {"search": {"method": "icp"}, "pipelined": False},
    "hill climb, combined (default)": {},
    "hill climb, tiles not cropped": {"likelihood": {"crop": False}},
    "hill climb, unoptimised (whole body, whole image)": {"draw_moving_only": False,
                                                          "likelihood": {"crop": False}},
    "hill climb, model-based only": {"evidence": {"use": False}},
    "hill climb, 1,500-triangle mesh": {"likelihood": {"mesh_faces": 1500}},
    "hill climb, 2 passes": {"search": {"max_passes": 2}},
    "hill climb, half-resolution likelihood": {"likelihood": {"downsample": 2}},
    "hill climb, no end moves": {"search": {"end_reach_m": 0.0}},
    "hill climb, one render process": {"render_processes": 1},
}
SIZES = ((176, 144), (320, 240), (640, 480))
# The solver at each image size: the bundled recordings resized (nearest), intrinsics scaled.
SIZE_CONFIGS: dict[str, dict] = {"ICP solver": {"search": {"method": "icp"}}}
TRIANGLES = (1000, 1500, 3000, 6000, 12000)


class _Bench:
    """A standing body at 3 m, one renderer per variant, and pools of perturbed poses."""

    def __init__(self, camera: Intrinsics, faces: int | None = None, batch: int = 256,
                 pooled: bool = False) -> None:
        self.body = BodyModel(tracking_faces=faces)
        self.base = self.body.standing_state((0.0, 0.0, 3.0))
        self.rng = np.random.default_rng(0)
        observed = self.base.copy()
        observed[6:] += self.rng.normal(0.0, 0.05, len(observed) - 6)
        self.renderers: dict[tuple[bool, int], GLDepthRenderer | PooledRenderer] = {}
        model = ErrorModel(truncation_m=0.1)
        for crop, processes in ((False, 1), (True, 1)) + (((True, 2),) if pooled else ()):
            r = (GLDepthRenderer(camera, model, batch=batch, crop=crop) if processes == 1
                 else PooledRenderer(camera, model, batch=batch, crop=crop, processes=processes))
            r.set_mesh(self.body.tracking_mesh)
            r.set_observation(r.render_depth(self.body.skin_matrices(observed[None]))[0])
            self.renderers[crop, processes] = r
        self.base_skin = self.body.skin_matrices(self.base[None])[0]

    def pool(self, parts: frozenset[int]) -> np.ndarray:
        """1,024 poses moving only these parts' degrees of freedom."""
        dofs = [d for d, dof in enumerate(DOFS) if dof.part in parts and d >= 3]
        states = np.repeat(self.base[None], 1024, axis=0)
        states[:, dofs] += self.rng.normal(0.0, 0.3, (1024, len(dofs)))
        return self.body.skin_matrices(states).astype(np.float32)

    def scorer(self, parts: frozenset[int] | None, crop: bool,
               processes: int = 1) -> Callable[[np.ndarray], np.ndarray]:
        """errors of the whole body (parts None) or of moves of these parts only."""
        r = self.renderers[crop, processes]
        if parts is None:
            return r.errors
        return lambda m: r.errors_moving(m, self.base_skin, parts)

    def close(self) -> None:
        for r in self.renderers.values():
            r.close()


def _take_turns(cases: list[tuple[Callable[[np.ndarray], np.ndarray], np.ndarray, int]],
                seconds: float) -> np.ndarray:
    """Best hypotheses/s of each (score, pool, batch) case, windows taken in turn so that a
    busy spell on a shared machine slows every case alike."""
    for score, pool, n in cases:
        score(pool[:n])  # warm up: shader variants, first-touch of the atlas
    rounds = max(1, round(seconds / WINDOW_S))
    rates = np.array([[_window(score, pool, n, r * n) for score, pool, n in cases]
                      for r in range(rounds)])
    return rates.max(axis=0)


def _moves() -> dict[str, frozenset[int] | None]:
    return {"whole body": None, "arm": descendants(DOFS[dof_index("l_shoulder.rx")].part),
            "forearm": descendants(DOFS[dof_index("l_elbow.flex")].part)}


def renderer_rates(seconds: float = 4.0, batch: int = 48) -> list[dict]:
    """Hypotheses/s of each renderer variant at 176 x 144 against the naive baseline."""
    bench = _Bench(_camera(176, 144), pooled=True)
    whole = bench.pool(frozenset(range(bench.body.n_parts)))
    names = ["naive (one at a time, whole body, whole image)"]
    cases = [(bench.renderers[False, 1].errors_naive, whole, 1)]
    for move, parts in _moves().items():
        pool = whole if parts is None else bench.pool(parts)
        drawn = "whole body" if parts is None else f"only the {move} drawn"
        for crop, processes in ((False, 1), (True, 1), (True, 2)):
            names.append(f"batch {batch}, {drawn}, " + ("cropped tiles" if crop else "whole image")
                         + (f", {processes} processes" if processes > 1 else ""))
            cases.append((bench.scorer(parts, crop, processes), pool, batch))
    best = _take_turns(cases, seconds)
    bench.close()
    return [{"variant": name, "batch": n, "hypotheses_per_s": round(float(b), 1),
             "speedup_vs_naive": round(float(b / best[0]), 2)}
            for name, (_, _, n), b in zip(names, cases, best, strict=True)]


def scaling(seconds: float = 2.0, batch: int = 48) -> list[dict]:
    """Hypotheses/s (cropped tiles) of whole-body and forearm moves against image size (the
    default mesh) and against the tracking mesh's triangle count (at 176 x 144)."""
    rows = []
    settings = [(size, None) for size in SIZES] + [((176, 144), f) for f in TRIANGLES]
    for (width, height), faces in settings:
        bench = _Bench(_camera(width, height), faces)
        moves = {k: v for k, v in _moves().items() if k != "arm"}
        cases = [(bench.scorer(parts, True),
                  bench.pool(frozenset(range(bench.body.n_parts))) if parts is None else bench.pool(parts),
                  batch) for parts in moves.values()]
        rates = _take_turns(cases, seconds)
        row = {"width": width, "height": height, "triangles": len(bench.body.tracking_mesh.faces),
               **{f"{move}_hypotheses_per_s": round(float(r), 1)
                  for move, r in zip(moves, rates, strict=True)}}
        bench.close()
        rows.append(row)
        print(f"  {width}x{height} {row['triangles']:6d} triangles: "
              f"whole body {row['whole body_hypotheses_per_s']:7.0f} hyp/s, "
              f"forearm {row['forearm_hypotheses_per_s']:7.0f} hyp/s", flush=True)
    return rows


def call_costs(seconds: float = 2.0) -> list[dict]:
    """Per kind of move (whole body, arm, forearm), the fixed and per-hypothesis milliseconds
    of one call: a least-squares line through the best time of calls of each size in
    CALL_SIZES (one process, cropped tiles, the still parts already drawn)."""
    bench = _Bench(_camera(176, 144))
    whole = bench.pool(frozenset(range(bench.body.n_parts)))
    rows = []
    for move, parts in _moves().items():
        pool = whole if parts is None else bench.pool(parts)
        rates = _take_turns([(bench.scorer(parts, True), pool, n) for n in CALL_SIZES], seconds)
        call_ms = 1000.0 * np.array(CALL_SIZES) / rates
        per_hypothesis, fixed = np.polyfit(CALL_SIZES, call_ms, 1)
        rows.append({"move": move, "fixed_ms": round(float(fixed), 3),
                     "per_hypothesis_ms": round(float(per_hypothesis), 3),
                     "call_ms": {str(n): round(float(t), 3)
                                 for n, t in zip(CALL_SIZES, call_ms, strict=True)}})
    bench.close()
    return rows


def resized(rec: Recording, width: int, height: int) -> Recording:
    """The recording at another image size (nearest-neighbour, no new depth values), its
    intrinsics scaled per axis to match: what a camera of that resolution would give of the
    same scene."""
    k = rec.intrinsics
    sx, sy = width / k.width, height / k.height
    intr = Intrinsics(k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5, width, height)
    depth = np.stack([cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST) for d in rec.depth])
    return dataclasses.replace(rec, depth=depth, intrinsics=intr, amplitude=None)


def tracker_rates(recordings: dict[str, Recording], params: TrackerParams,
                  configs: dict[str, dict] = CONFIGS) -> list[dict]:
    """Each configuration on each recording; rows with speed, stage times and accuracy."""
    rows = []
    base = params.to_dict()
    for name, change in configs.items():
        p = TrackerParams.from_dict(_merged(base, change))
        for rec_name, rec in recordings.items():
            clear_mesh_cache()  # every row's start builds its bodies, as a fresh tracker's does
            wall, cpu = time.perf_counter(), _cpu_seconds()
            result = track_recording(rec, p)
            wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
            m = evaluate(result, rec)
            steady = slice(1, None)  # the first frame is the automatic start
            hyp = result.extras["hypotheses"][steady]
            stage_ms = {k: round(1000 * float(np.median(result.extras[f"seconds_{k}"][steady])), 1)
                        for k in STAGES}
            row = {
                "config": name, "recording": rec_name, "frames": len(rec),
                "size": f"{rec.intrinsics.width} x {rec.intrinsics.height}",
                "fps": len(rec) / wall, "cpu_seconds_per_frame": cpu / len(rec),
                "start_s": float(result.frame_seconds[0]),
                "tracking_fps": 1.0 / float(np.median(result.frame_seconds[steady])),
                "median_stage_ms": stage_ms,
                "hypotheses_per_frame": float(hyp.mean()),
                "hypotheses_per_s": float(hyp.sum() / result.extras["seconds_search"][steady].sum()),
                "p_at_10cm": m["p_at_10cm"], "mean_error_mm": m["mean_error_mm"],
            }
            rows.append(row)
            print(f"{name:<38} {rec_name:<8} {row['fps']:5.2f} frames/s "
                  f"({row['tracking_fps']:5.2f} after the start)  {row['cpu_seconds_per_frame']:5.2f} "
                  f"CPU s/frame  {row['hypotheses_per_frame']:6.0f} hyp/frame  P@10cm {row['p_at_10cm']:.3f}",
                  flush=True)
    return rows


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished render helpers (the tracker closes them)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def _merged(base: dict, change: dict) -> dict:
    out = dict(base)
    for key, value in change.items():
        out[key] = _merged(base[key], value) if isinstance(value, dict) else value
    return out


def run_speed_bench(out_dir: Path, params: TrackerParams, frames: int = 20,
                    recordings: list[Path] | None = None, seconds: float = 4.0,
                    docs: DocsTarget | None = None, configs: list[str] | None = None) -> dict:
    """Both parts; prints tables, writes speed.json and speed.md into `out_dir` (and with `docs`
    the same tables into the "speed" section of that benchmarks file). `configs` names the
    tracker configurations to run (default: all of CONFIGS)."""
    unknown = sorted(set(configs or []) - set(CONFIGS))
    if unknown:
        raise ValueError(f"no tracker configuration {unknown[0]!r}; choose from {', '.join(CONFIGS)}")
    chosen = {k: v for k, v in CONFIGS.items() if not configs or k in configs}
    repo = Path(__file__).resolve().parents[2]
    paths = recordings or sorted((repo / "recordings").glob("*.npz"))
    recs = {p.stem: load_recording(p).first(frames) for p in paths}
    print("renderer variants, 176 x 144 (best window of each, taking turns):")
    render = renderer_rates(seconds)
    for r in render:
        print(f"  {r['variant']:<36} {r['hypotheses_per_s']:8.0f} hyp/s  {r['speedup_vs_naive']:5.2f}x naive")
    print("scaling with image size and triangle count (cropped tiles, batch 48):")
    scale = scaling(seconds / 2)
    print("cost of one scoring call (fixed + per hypothesis), and the calls of a tracked frame:")
    costs = call_costs(seconds / 2)
    first = next(iter(recs))
    pattern = {"recording": first, **call_pattern(recs[first], params)}
    calls_table = calls_markdown(costs, pattern)
    print(calls_table, end="")
    print(f"tracker configurations, first {frames} frames of each recording:")
    rows = tracker_rates(recs, params, chosen)
    print("the solver at each image size:")
    sized = {f"{n} {w}x{h}": resized(r, w, h) for n, r in recs.items() for w, h in SIZES[1:]}
    size_rows = [*(r for r in rows if r["config"] in SIZE_CONFIGS),
                 *tracker_rates(sized, params, SIZE_CONFIGS)]
    report = {"renderer": render, "scaling": scale, "call_costs": costs, "call_pattern": pattern,
              "tracker": rows, "sizes": size_rows, "frames_per_recording": frames,
              "params": params.to_dict()}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "speed.json").write_text(json.dumps(report, indent=1))
    (out_dir / "speed.md").write_text(markdown(report) + "\n" + calls_table)
    if docs is not None:
        docs.write("speed", markdown(report) + "\n" + calls_table)
    return report


def markdown(report: dict) -> str:
    """The two tables; tracker rows averaged over the recordings of each configuration."""
    lines = ["| renderer variant (176 x 144) | hypotheses/s | vs naive |", "| --- | ---: | ---: |"]
    lines += [f"| {r['variant']} | {r['hypotheses_per_s']:.0f} | {r['speedup_vs_naive']:.2f}x |"
              for r in report["renderer"]]
    lines += ["", "| image | triangles | whole body hypotheses/s | forearm hypotheses/s |",
              "| --- | ---: | ---: | ---: |"]
    lines += [f"| {r['width']} x {r['height']} | {r['triangles']} | "
              f"{r['whole body_hypotheses_per_s']:.0f} | {r['forearm_hypotheses_per_s']:.0f} |"
              for r in report.get("scaling", [])]
    columns = ("frames/s after the start (median) | start s (median) | frames/s | CPU s/frame | "
               "preprocess ms | detect ms | search ms | evidence ms | finish ms | renders/frame | "
               "P@10cm | mean mm |")
    rule = "| --- |" + " ---: |" * 12
    lines += ["", "| tracker configuration | " + columns, rule]
    lines += _config_lines(report["tracker"], lambda r: r["config"])
    if report.get("sizes"):
        lines += ["", "| solver, image size | " + columns, rule]
        lines += _config_lines(report["sizes"], lambda r: f"{r['config']}, {r.get('size', '')}")
    return "\n".join(lines) + "\n"


def _config_lines(rows: list[dict], key: Callable[[dict], str]) -> list[str]:
    """One table line per group of rows: medians over the recordings of the per-frame rates and
    the start, frame-weighted means of the rest."""
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(key(row), []).append(row)
    lines = []
    for name, group in groups.items():
        frames = sum(r["frames"] for r in group)

        def mean(k: str, group: list[dict] = group, frames: int = frames) -> float:
            return sum(r[k] * r["frames"] for r in group) / frames

        def stage(k: str, group: list[dict] = group) -> float:
            return float(np.mean([r["median_stage_ms"].get(k, 0.0) for r in group]))

        fps = float(np.median([r["tracking_fps"] for r in group]))
        start = float(np.median([r.get("start_s", np.nan) for r in group]))
        stages = " | ".join(f"{stage(k):.1f}" for k in STAGES)
        lines.append(f"| {name} | {fps:.1f} | {start:.2f} | {mean('fps'):.2f} | "
                     f"{mean('cpu_seconds_per_frame'):.3f} | {stages} | {mean('hypotheses_per_frame'):.0f} | "
                     f"{mean('p_at_10cm'):.3f} | {mean('mean_error_mm'):.1f} |")
    return lines
