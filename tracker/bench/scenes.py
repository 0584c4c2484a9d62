"""`python -m tracker.bench.scenes [--frames N] [--scene NAME] ...`: the tracker on hard scenes.

Each scene of tracker/bench/hard_scenes.py is generated (cached by its definition), tracked from an
automatic start and scored: P@10cm and mean error over the frames with ground truth (none while
the subject is out of view), frames lost (no estimate, or status "lost" or "no_subject", while
the subject is in view), rows the tracker made up while nobody was in view, and how many frames
it took to track well again after the subject came back and after each loss. Writes
`scenes.json`, `scenes.md` and `scenes.png` (per-frame scores) to the output folder.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from tracker.bench.hard_scenes import HardScene, hard_scenes, make_scene_recording
from tracker.bench.report import DocsTarget
from tracker.evaluate.joints import THRESHOLD_MM, evaluate
from tracker.io.recording import Recording, RecordingError, gt_in_vocabulary, load_recording
from tracker.io.results import TrackResult
from tracker.params import TrackerParams
from tracker.track import track_recording

REPO = Path(__file__).resolve().parents[2]
RECOVERED_SHARE = 0.75  # a frame is tracked well when this share of its joints is within 10 cm
WHOLE_VIEW_SHARE = 0.8  # back in view: at least this share of the subject's usual visible pixels
LOST_STATUS = ("lost", "no_subject")


def frame_scores(result: TrackResult, recording: Recording) -> np.ndarray:
    """(T,) share of each frame's joints within 10 cm (a missing estimate is a miss); NaN for
    frames without ground truth."""
    gt = gt_in_vocabulary(recording).astype(np.float64)
    has_gt = np.isfinite(gt).all(axis=-1)
    error_mm = np.linalg.norm(result.joints.astype(np.float64) - gt, axis=-1) * 1000.0
    within = has_gt & (np.nan_to_num(error_mm, nan=np.inf) <= THRESHOLD_MM)
    counts = has_gt.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, within.sum(axis=1) / counts, np.nan)


def _run_starts(mask: np.ndarray) -> list[int]:
    """Frames where a run of True begins."""
    return [int(t) for t in np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))]


def _frames_until(good: np.ndarray, start: int) -> int | None:
    """Frames from `start` to the first good frame at or after it; None if there is none."""
    later = np.flatnonzero(good[start:])
    return int(later[0]) if len(later) else None


def scene_metrics(result: TrackResult, recording: Recording) -> dict:
    """The benchmark's numbers for one tracked scene recording (its meta holds `body_pixels`)."""
    m = evaluate(result, recording)
    scores = frame_scores(result, recording)
    body = np.asarray(recording.meta["body_pixels"])
    status = np.asarray(result.extras["status"]).astype(str)
    has_row = np.isfinite(result.joints).all(axis=(1, 2))
    away = body == 0
    lost = ~away & (~has_row | np.isin(status, LOST_STATUS))
    good = (scores >= RECOVERED_SHARE) & ~lost
    whole = body >= WHOLE_VIEW_SHARE * np.median(body[~away]) if (~away).any() else np.zeros_like(away)
    returns = [int(start + np.argmax(whole[start:])) for start in _run_starts(~away)
               if start > 0 and whole[start:].any()]  # fmt: skip
    return {
        "frames": len(recording),
        "p_at_10cm": m["p_at_10cm"],
        "mean_error_mm": m["mean_error_mm"],
        "fps": m["fps"],
        "out_of_view": int(away.sum()),
        "rows_while_out_of_view": int((away & has_row).sum()),
        "lost": int(lost.sum()),
        "returns": returns,
        "recover_after_return": [_frames_until(good, t) for t in returns],
        "losses": _run_starts(lost),
        "recover_after_loss": [_frames_until(good, t) for t in _run_starts(lost)],
        "status": status.tolist(),
        "frame_scores": [None if np.isnan(v) else round(float(v), 3) for v in scores],
    }


def _scene_key(hard: HardScene, frames: int, full: bool) -> str:
    text = json.dumps([asdict(hard), frames, full], sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:10]


def run_scene_bench(out_dir: Path, params: TrackerParams, frames: int, motion_dir: Path | None,
                    names: list[str] | None = None, docs: DocsTarget | None = None) -> dict:  # fmt: skip
    """Generate (or reuse), track and score each scene; write JSON, Markdown and a picture.

    Without `motion_dir` the scenes are the quick kind (swaying in place, half resolution). With
    `docs`, the table replaces the "scenes" section of that benchmarks file.
    """
    scenes = hard_scenes(frames)
    unknown = [n for n in names or [] if n not in scenes]
    if unknown:
        raise ValueError(f"unknown scene {unknown[0]!r}; choose from {', '.join(scenes)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = out_dir / "scene_recordings"
    cache.mkdir(exist_ok=True)
    rows = []
    for name, hard in scenes.items():
        if names and name not in names:
            continue
        path = cache / f"{name}-{_scene_key(hard, frames, motion_dir is not None)}.npz"
        if not path.exists():
            make_scene_recording(hard, frames, path, motion_dir)
        rec = load_recording(path)
        started = time.perf_counter()
        with tqdm(total=len(rec), desc=name, unit="frame", leave=False, file=sys.stderr) as bar:
            result = track_recording(rec, params, on_frame=lambda r, dt: bar.update(1))
        row = {"scene": name, "what": hard.what, **scene_metrics(result, rec),
               "wall_seconds": time.perf_counter() - started}  # fmt: skip
        rows.append(row)
        print(markdown_row(row), flush=True)
    report = {"frames_per_scene": frames, "full_size": motion_dir is not None, "params": params.to_dict(),
              "rows": rows}  # fmt: skip
    (out_dir / "scenes.json").write_text(json.dumps(report, indent=1))
    (out_dir / "scenes.md").write_text(markdown_table(rows))
    if rows:
        cv2.imwrite(str(out_dir / "scenes.png"), score_picture(rows))
    if docs is not None and rows:
        docs.write("scenes", markdown_table(rows))
    return report


def _frames_text(values: list[int | None]) -> str:
    return ", ".join("never" if v is None else str(v) for v in values) or "-"


def markdown_row(r: dict) -> str:
    p = "-" if r["p_at_10cm"] is None else f"{r['p_at_10cm']:.3f}"
    err = "-" if r["mean_error_mm"] is None else f"{r['mean_error_mm']:.1f}"
    fps = "-" if r["fps"] is None else f"{r['fps']:.2f}"
    return (f"| {r['scene']} | {r['frames']} | {p} | {err} | {r['lost']} | {r['out_of_view']} | "
            f"{r['rows_while_out_of_view']} | {_frames_text(r['recover_after_return'])} | "
            f"{_frames_text(r['recover_after_loss'])} | {fps} |")  # fmt: skip


def markdown_table(rows: list[dict]) -> str:
    """The benchmark's table (docs/benchmarks.md): one row per scene."""
    lines = [
        "| scene | frames | P@10cm | mean error (mm) | frames lost | out of view | rows while out "
        "| frames to recover after return | after each loss | frames/s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: |",
    ]
    return "\n".join(lines + [markdown_row(r) for r in rows]) + "\n"


def score_picture(rows: list[dict], cell: int = 10, label_width: int = 96) -> np.ndarray:
    """One strip per scene, one cell per frame: red to green by the frame's share of joints
    within 10 cm, dark red where the frame is lost, light grey while the subject is out of view."""
    frames = max(r["frames"] for r in rows)
    image = np.full((len(rows) * (cell + 3) + 3, label_width + frames * cell + 3, 3), 255, np.uint8)
    for i, r in enumerate(rows):
        y = 3 + i * (cell + 3)
        cv2.putText(image, r["scene"], (3, y + cell - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
        for t, (score, status) in enumerate(zip(r["frame_scores"], r["status"], strict=True)):
            if score is None:
                colour = (215, 215, 215)
            elif status in LOST_STATUS:
                colour = (40, 30, 140)
            else:  # BGR: red at 0, yellow at 0.5, green at 1
                colour = (40, int(70 + 170 * min(2 * score, 1.0)), int(230 * min(2 - 2 * score, 1.0)))
            x = label_width + t * cell
            image[y : y + cell, x : x + cell - 1] = colour
    return image


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tracker.bench.scenes", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=50, help="frames per scene (default 50)")
    p.add_argument("--scene", action="append", help="only this scene; repeatable")
    p.add_argument("--params", help="tracker parameter JSON (default: the defaults)")
    p.add_argument("--motion-dir", default=str(REPO.parent / "shared" / "motion"),
                   help="motion clips (default: ../shared/motion)")  # fmt: skip
    p.add_argument("--quick", action="store_true",
                   help="swaying in place at half resolution, no motion clips needed")  # fmt: skip
    p.add_argument("--out-dir", default=str(REPO / "bench_results"))
    p.add_argument("--json", action="store_true", help="also print the JSON")
    args = p.parse_args(argv)
    motion_dir = None if args.quick else Path(args.motion_dir)
    try:
        if args.frames < 2:
            raise ValueError(f"--frames must be at least 2, not {args.frames}")
        if motion_dir is not None and not motion_dir.is_dir():
            raise ValueError(f"motion folder {motion_dir} not found; pass --motion-dir or --quick")
        params = TrackerParams.from_json(Path(args.params).read_text()) if args.params else TrackerParams()
        report = run_scene_bench(Path(args.out_dir), params, args.frames, motion_dir, args.scene)
    except OSError as exc:
        print(f"error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    except (ValueError, RecordingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
