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
from pathlib import Path

import numpy as np

from tracker.bench.report import DocsTarget
from tracker.evaluate.joints import evaluate
from tracker.io.formats.utd_mhad import convert_utd_mhad
from tracker.io.recording import JOINT_NAMES, gt_in_vocabulary, load_recording
from tracker.params import TrackerParams
from tracker.track import track_recording


def sequences(folder: Path, names: list[str] | None = None) -> list[Path]:
    """The depth files of the dataset folder (all, or those whose stem starts with one of
    `names`), in action order."""
    found = sorted((folder / "Depth").glob("*_depth.mat"), key=lambda p: int(p.name[1:].split("_")[0]))
    if names:
        found = [p for p in found if any(p.stem.startswith(f"{n}_") or p.stem == n for n in names)]
    return found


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
        rec = load_recording(converted).first(frames)
        row: dict = {"sequence": path.stem.removesuffix("_depth"), "frames": len(rec)}
        reference = gt_in_vocabulary(rec).astype(np.float64)
        for name, params in configs.items():
            started = time.perf_counter()
            result = track_recording(rec, params)
            m = evaluate(result, rec)
            offsets = body_frame_offsets(result.joints.astype(np.float64), reference)
            row[name] = {"p_at_10cm": m["p_at_10cm"], "mean_error_mm": m["mean_error_mm"],
                         "seconds": time.perf_counter() - started,
                         "per_joint_mm": {k: v["mean_error_mm"] for k, v in m["per_joint"].items()},
                         "per_joint_p": {k: v["p_at_10cm"] for k, v in m["per_joint"].items()},
                         "offset_sum_m": np.nansum(offsets, axis=0).tolist(),
                         "offset_count": np.isfinite(offsets).all(axis=2).sum(axis=0).tolist()}
            print(f"{row['sequence']:<10} {name:<32} P@10cm {m['p_at_10cm']:.3f} "
                  f"{m['mean_error_mm']:6.1f} mm", flush=True)  # fmt: skip
        rows.append(row)
    overall = {name: _pooled(rows, name) for name in configs}
    out = {"frames_per_sequence": frames, "rows": rows, "overall": overall}
    (out_dir / "kinect.json").write_text(json.dumps(out, indent=2))
    if docs is not None:
        docs.write("kinect", markdown(out, list(configs)))
    return out


def body_frame(joints: np.ndarray) -> np.ndarray:
    """(T, 16, 3) skeleton -> (T, 3, 3) rows up (pelvis to between the shoulders), left, forward
    of its body (the subject's own left; forward out of the chest), NaN where a hip or shoulder
    is missing."""
    j = {n: joints[:, JOINT_NAMES.index(n)]
         for n in ("pelvis", "left_shoulder", "right_shoulder", "left_hip", "right_hip")}  # fmt: skip
    up = 0.5 * (j["left_shoulder"] + j["right_shoulder"]) - j["pelvis"]
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    left = j["left_hip"] - j["right_hip"]
    left -= (left * up).sum(axis=1, keepdims=True) * up
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    return np.stack([up, left, np.cross(left, up)], axis=1)


def body_frame_offsets(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(T, 16, 3) estimate - reference per joint, in the reference's body frame (up, left,
    forward): where a convention differs (a "spine" joint lower than the sternum, hips higher), the
    offset is the same frame after frame, unlike an error."""
    return np.einsum("tab,tjb->tja", body_frame(reference), estimate - reference)


def _weighted(values: list[float | None], weights: np.ndarray) -> float:
    """The weighted mean of the values there are (None: a joint the reference lacks); NaN if none."""
    v = np.array([np.nan if x is None else x for x in values], float)
    known = np.isfinite(v)
    return float((weights[known] * v[known]).sum() / weights[known].sum()) if known.any() else float("nan")


def _pooled(rows: list[dict], name: str) -> dict:
    """P@10cm and mean error over every frame of every sequence, and per joint; each joint's mean
    offset from the reference in its body frame (mm)."""
    w = np.array([r["frames"] for r in rows], float)
    p = np.array([r[name]["p_at_10cm"] for r in rows])
    e = np.array([r[name]["mean_error_mm"] for r in rows])
    joints = {j: _weighted([r[name]["per_joint_mm"][j] for r in rows], w) for j in JOINT_NAMES}
    joint_p = {j: _weighted([r[name]["per_joint_p"][j] for r in rows], w) for j in JOINT_NAMES}
    total = np.sum([r[name]["offset_sum_m"] for r in rows], axis=0)
    count = np.sum([r[name]["offset_count"] for r in rows], axis=0)
    offsets = 1000.0 * total / np.maximum(count, 1)[:, None]
    return {"p_at_10cm": float((w * p).sum() / w.sum()), "mean_error_mm": float((w * e).sum() / w.sum()),
            "frames": int(w.sum()), "per_joint_mm": joints, "per_joint_p": joint_p,
            "offset_mm": {j: [round(float(v), 1) for v in offsets[k]] for k, j in enumerate(JOINT_NAMES)}}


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
    lines += ["", "Per joint: P@10cm, mean distance, and the mean offset of the estimate from Kinect's joint",
              "in the body's own axes (mm; up, the subject's left, forward). An offset that stays the",
              "same frame after frame is a difference of definition, not of tracking.", "",
              "| joint | " + " | ".join(f"P@10cm {n} | mean mm {n} | offset up, left, fwd {n}" for n in names)
              + " |", "| --- | " + " | ".join("---: | ---: | ---:" for _ in names) + " |"]  # fmt: skip
    for j in JOINT_NAMES:
        if not all(np.isfinite(total[n]["per_joint_mm"][j]) for n in names):
            lines.append(f"| {j} | " + " | ".join("- | - | -" for _ in names) + " |")  # no reference
            continue
        cells = [f"{total[n]['per_joint_p'][j]:.2f} | {total[n]['per_joint_mm'][j]:.1f} | "
                 + ", ".join(f"{v:.0f}" for v in total[n]["offset_mm"][j]) for n in names]  # fmt: skip
        lines.append(f"| {j} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
