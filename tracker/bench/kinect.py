"""Real Kinect v1 sequences against Kinect's own skeleton (`python -m tracker.bench kinect`).

The UTD-MHAD sequences in `../shared/realdata/utd_mhad_s1/` (converted on the way, see
tracker.io.formats.utd_mhad) are tracked with each tracker configuration, the camera taken as
upright, and scored against the Kinect SDK's skeleton. That skeleton is an estimate with its own
conventions (hips higher and wider than anatomical, the chest a mid-torso "spine" joint), so the
figures are agreement with Kinect, a check on real sensor data, not accuracy against ground truth.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.evaluate.joints import evaluate
from tracker.io.formats.utd_mhad import convert_utd_mhad
from tracker.io.recording import JOINT_NAMES, Recording, load_recording
from tracker.params import TrackerParams
from tracker.track import track_recording


def sequences(folder: Path, names: list[str] | None = None) -> list[Path]:
    """The depth files of the dataset folder (all, or those whose stem starts with one of
    `names`), in action order."""
    found = sorted((folder / "Depth").glob("*_depth.mat"), key=lambda p: int(p.name[1:].split("_")[0]))
    if names:
        found = [p for p in found if any(p.stem.startswith(f"{n}_") or p.stem == n for n in names)]
    return found


def _first_frames(rec: Recording, frames: int) -> Recording:
    """The recording's first `frames` frames."""
    n = min(frames, len(rec))
    return replace(rec, depth=rec.depth[:n], timestamps=rec.timestamps[:n],
                   amplitude=None if rec.amplitude is None else rec.amplitude[:n],
                   gt_joints=None if rec.gt_joints is None else rec.gt_joints[:n])  # fmt: skip


def run_kinect_bench(folder: Path, out_dir: Path, configs: dict[str, TrackerParams], frames: int,
                     names: list[str] | None = None, docs: DocsTarget | None = None) -> dict:
    """Each configuration on the first `frames` frames of each sequence; rows and pooled figures."""
    paths = sequences(folder, names)
    if not paths:
        raise FileNotFoundError(f"no UTD-MHAD *_depth.mat files under {folder / 'Depth'}")
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in paths:
        converted = out_dir / f"{path.stem}.npz"
        if not converted.exists():
            convert_utd_mhad(path, converted)
        rec = _first_frames(load_recording(converted), frames)
        row: dict = {"sequence": path.stem.removesuffix("_depth"), "frames": len(rec)}
        for name, params in configs.items():
            started = time.perf_counter()
            result = track_recording(rec, params)
            m = evaluate(result, rec)
            row[name] = {"p_at_10cm": m["p_at_10cm"], "mean_error_mm": m["mean_error_mm"],
                         "seconds": time.perf_counter() - started,
                         "per_joint_mm": {k: v["mean_error_mm"] for k, v in m["per_joint"].items()}}
            print(f"{row['sequence']:<10} {name:<32} P@10cm {m['p_at_10cm']:.3f} "
                  f"{m['mean_error_mm']:6.1f} mm", flush=True)  # fmt: skip
        rows.append(row)
    overall = {name: _pooled(rows, name) for name in configs}
    out = {"frames_per_sequence": frames, "rows": rows, "overall": overall}
    (out_dir / "kinect.json").write_text(json.dumps(out, indent=2))
    if docs is not None:
        docs.write("kinect", markdown(out, list(configs)))
    return out


def _pooled(rows: list[dict], name: str) -> dict:
    """P@10cm and mean error over every frame of every sequence, and per joint."""
    w = np.array([r["frames"] for r in rows], float)
    p = np.array([r[name]["p_at_10cm"] for r in rows])
    e = np.array([r[name]["mean_error_mm"] for r in rows])
    joints = {j: float(np.nansum(w * np.array([r[name]["per_joint_mm"][j] for r in rows])) / w.sum())
              for j in JOINT_NAMES}  # fmt: skip
    return {"p_at_10cm": float((w * p).sum() / w.sum()), "mean_error_mm": float((w * e).sum() / w.sum()),
            "frames": int(w.sum()), "per_joint_mm": joints}  # fmt: skip


def markdown(out: dict, names: list[str]) -> str:
    """The per-sequence table, the pooled row and the per-joint means."""
    head = "| sequence | frames | " + " | ".join(f"P@10cm {n} | mean mm {n}" for n in names) + " |"
    lines = [
        "Agreement with the Kinect SDK's skeleton (its own estimate, not ground truth) on real Kinect v1",
        f"sequences of UTD-MHAD subject 1, the first {out['frames_per_sequence']} frames of each, camera",
        "taken as upright.",
        "",
        head,
        "| --- | ---: | " + " | ".join("---: | ---:" for _ in names) + " |",
    ]
    for r in out["rows"]:
        cells = " | ".join(f"{r[n]['p_at_10cm']:.3f} | {r[n]['mean_error_mm']:.1f}" for n in names)
        lines.append(f"| {r['sequence']} | {r['frames']} | {cells} |")
    total = out["overall"]
    cells = " | ".join(f"{total[n]['p_at_10cm']:.3f} | {total[n]['mean_error_mm']:.1f}" for n in names)
    lines.append(f"| **all** | {total[names[0]]['frames']} | {cells} |")
    lines += ["", "| joint | " + " | ".join(f"mean mm {n}" for n in names) + " |",
              "| --- | " + " | ".join("---:" for _ in names) + " |"]  # fmt: skip
    for j in JOINT_NAMES:
        lines.append(f"| {j} | " + " | ".join(f"{total[n]['per_joint_mm'][j]:.1f}" for n in names) + " |")
    return "\n".join(lines) + "\n"
