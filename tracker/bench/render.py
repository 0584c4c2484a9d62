"""Renderer benchmark: hypotheses per second, batched GL path against one-at-a-time.

Every hypothesis is a perturbed standing pose of the real tracking mesh at ~2.5 m, scored
against one observed frame (the unperturbed pose rendered), the work the likelihood does.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.io.recording import Intrinsics
from tracker.likelihood.gl import GLDepthRenderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel

HFOV_FX_AT_176 = 220.0  # focal length giving 43.6 degrees across 176 pixels; scaled per size
WINDOW_S = 0.25  # one timing window; cases take turns window by window


def _camera(width: int, height: int) -> Intrinsics:
    f = HFOV_FX_AT_176 * width / 176.0
    return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def _window(score: Callable[[np.ndarray], np.ndarray], pool: np.ndarray, n: int, at: int) -> float:
    """Hypotheses/s of score() on n at a time, over >= WINDOW_S and at least one call."""
    done, t0 = 0, time.perf_counter()
    while done == 0 or time.perf_counter() - t0 < WINDOW_S:
        start = (at + done) % (len(pool) - n + 1)
        score(pool[start : start + n])
        done += n
    return done / (time.perf_counter() - t0)


def run_render_bench(
    sizes: Sequence[tuple[int, int]] = ((176, 144), (320, 240)),
    batches: Sequence[int] = (1, 16, 64, 256),
    seconds_per_case: float = 2.0,
    out_path: Path | str | None = Path("bench_results/render.json"),
    docs: DocsTarget | None = None,
) -> dict:
    """Measure, print a table and write JSON: hypotheses/s per camera size and batch size.

    "naive" draws, scores and reads back one hypothesis at a time (`errors_naive`); the batched
    rows use `errors` with that many hypotheses per call, each call one draw. Rates are the best
    of seconds_per_case / WINDOW_S windows per case (the mean is recorded too). With `docs`, the
    Markdown table replaces the "render" section of that benchmarks file.
    """
    body = BodyModel()
    mesh = body.tracking_mesh
    rng = np.random.default_rng(0)
    base = body.standing_state((0.0, 0.0, 2.5))
    noise = rng.normal(0.0, 1.0, (2048, body.n_dof))
    noise[:, :3] *= 0.05  # metres
    noise[:, 3:] *= 0.1  # radians
    pool = body.skin_matrices(base + noise).astype(np.float32)
    model = ErrorModel(truncation_m=0.1)
    observed_pose = body.skin_matrices(base[None])
    variants = [("naive", 1)] + [("batched", int(b)) for b in batches]
    rounds = max(1, round(seconds_per_case / WINDOW_S))
    cases = []
    print(f"{'size':>9} {'variant':>8} {'batch':>5} {'hyp/s':>8} {'vs naive':>8} {'mean':>8}")
    for width, height in sizes:
        camera = _camera(width, height)
        renderers = [GLDepthRenderer(camera, model, batch=n) for _, n in variants]
        scores = []
        for (variant, n), renderer in zip(variants, renderers, strict=True):
            renderer.set_mesh(mesh)
            renderer.set_observation(renderer.render_depth(observed_pose)[0])
            scores.append(renderer.errors_naive if variant == "naive" else renderer.errors)
            scores[-1](pool[:n])  # warm up: shader variants, first-touch of the atlas
        # Take turns so that a busy spell on a shared machine slows every case alike, and
        # report each case's best window (the least disturbed) beside its mean.
        rates = np.array(
            [
                [
                    _window(score, pool, n, r * n)
                    for score, (_, n) in zip(scores, variants, strict=True)
                ]
                for r in range(rounds)
            ]
        )
        gl_renderer = renderers[0].ctx.info["GL_RENDERER"]
        for renderer in renderers:
            renderer.close()
        best, mean = rates.max(axis=0), rates.mean(axis=0)
        for (variant, n), b, m in zip(variants, best, mean, strict=True):
            cases.append(
                {
                    "width": width,
                    "height": height,
                    "variant": variant,
                    "batch": n,
                    "hypotheses_per_s": round(float(b), 1),
                    "mean_hypotheses_per_s": round(float(m), 1),
                    "speedup_vs_naive": round(float(b / best[0]), 2),
                }
            )
            size = f"{width}x{height}"
            print(f"{size:>9} {variant:>8} {n:>5} {b:>8.0f} {b / best[0]:>7.2f}x {m:>8.0f}")
    result = {
        "benchmark": "render",
        "gl_renderer": gl_renderer,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "mesh_triangles": mesh.n_faces,
        "mesh_vertices": mesh.n_vertices,
        "error_model": {"truncation_m": model.truncation_m, "window": model.window},
        "seconds_per_case": seconds_per_case,
        "window_s": WINDOW_S,
        "cases": cases,
    }
    if out_path is not None:
        out = Path(out_path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {out}")
    if docs is not None:
        docs.write("render", markdown(result))
    return result


def markdown(result: dict) -> str:
    """Hypotheses/s per image size (rows) and variant (columns), the speed-up over naive in brackets,
    so the batching's gain reads off one line per size."""
    cases = result["cases"]
    columns = list(dict.fromkeys((c["variant"], c["batch"]) for c in cases))
    heads = ["naive" if v == "naive" else f"batch {n}" for v, n in columns]
    lines = ["| size | " + " | ".join(heads) + " |", "| --- |" + " ---: |" * len(heads)]
    for size in dict.fromkeys((c["width"], c["height"]) for c in cases):
        row = {(c["variant"], c["batch"]): c for c in cases if (c["width"], c["height"]) == size}
        cells = [f"{row[k]['hypotheses_per_s']:,.0f}" + ("" if k[0] == "naive" else
                 f" ({row[k]['speedup_vs_naive']:.2f}x)") for k in columns]
        lines.append(f"| {size[0]}x{size[1]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"{result['mesh_triangles']:,}-triangle tracking mesh; renderer {result['gl_renderer']}; "
                 f"{result['seconds_per_case'] / result['window_s']:.0f} x {result['window_s']} s windows "
                 "per case, the best reported.")
    return "\n".join(lines) + "\n"
