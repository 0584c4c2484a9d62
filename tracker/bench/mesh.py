"""`bench mesh`: how long a body mesh takes to build, the surface's field taken on the whole
voxel grid (the baseline) against only near the surface (what `build_mesh` does), side by side.

A start builds a tracking mesh for each body shape it tries, and the viewer a display mesh for
the one it keeps, so this time is part of every start and of what a browser waits for.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.model.mesh import (
    RESOLUTIONS,
    body_capsules,
    grid_axes,
    surface_field,
    voxel_size,
    whole_grid_field,
)
from tracker.model.shape import BodyShape
from tracker.model.skeleton import build_skeleton


def start_shapes() -> list[BodyShape]:
    """Nine shapes like those a start tries: sizes, then arm and leg lengths."""
    base = BodyShape()
    return [base, base.scaled(0.95), base.scaled(1.05), BodyShape.for_height(1.6), BodyShape.for_height(1.9),
            base.with_limbs(arm_factor=0.92), base.with_limbs(arm_factor=1.08),
            base.with_limbs(leg_factor=0.94), base.with_limbs(leg_factor=1.06)]


def field_times(shape: BodyShape, resolution: str) -> dict:
    """Seconds for the field plus marching cubes both ways, and whether the meshes agree."""
    from skimage.measure import marching_cubes

    caps = body_capsules(shape, build_skeleton(shape))
    axes = grid_axes(caps, voxel_size(shape, resolution))
    t0 = time.perf_counter()
    whole = marching_cubes(whole_grid_field(caps, axes), level=0.0)
    t1 = time.perf_counter()
    near = marching_cubes(surface_field(caps, axes), level=0.0)
    t2 = time.perf_counter()
    same = bool(np.array_equal(whole[0], near[0]) and np.array_equal(whole[1], near[1]))
    return {"whole_grid_s": t1 - t0, "near_surface_s": t2 - t1, "same_mesh": same,
            "grid_points": int(np.prod([len(a) for a in axes]))}


def run_mesh_bench(out_dir: Path, docs: DocsTarget | None = None) -> dict:
    """Per resolution, the nine shapes' total time each way; writes mesh.json and prints a table
    (with `docs`, also into the "mesh" section of that benchmarks file)."""
    rows = []
    for resolution in RESOLUTIONS:
        times = [field_times(s, resolution) for s in start_shapes()]
        whole = sum(t["whole_grid_s"] for t in times)
        near = sum(t["near_surface_s"] for t in times)
        rows.append({"resolution": resolution, "shapes": len(times),
                     "grid_points": times[0]["grid_points"], "whole_grid_s": round(whole, 3),
                     "near_surface_s": round(near, 3), "speedup": round(whole / near, 2),
                     "same_mesh": all(t["same_mesh"] for t in times)})
    print(markdown(rows))
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"rows": rows}
    (out_dir / "mesh.json").write_text(json.dumps(report, indent=1))
    if docs is not None:
        docs.write("mesh", markdown(rows))
    return report


def markdown(rows: list[dict]) -> str:
    lines = ["| mesh | shapes | grid points (first) | whole grid s | near the surface s | speed-up "
             "| same mesh |",
             "| --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    lines += [f"| {r['resolution']} | {r['shapes']} | {r['grid_points']:,} | {r['whole_grid_s']:.2f} | "
              f"{r['near_surface_s']:.2f} | {r['speedup']:.2f}x | {'yes' if r['same_mesh'] else 'NO'} |"
              for r in rows]
    return "\n".join(lines) + "\n"
