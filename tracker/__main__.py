"""Command line: `python -m tracker {track,batch,evaluate,detect,camera,info,convert,export} ...`.

Errors a user can cause end as one sentence on stderr and exit status 2; a path a command
cannot write is found before the command does its work. The benchmarks, the recording generator
and detector training have their own: `python -m tracker.bench`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from tracker.params import TrackerParams
    from tracker.result import FrameResult

DEFAULT_EXPORT_FPS = 25.0  # the Stanford ToF rate, used when neither --fps nor --recording says
PROGRESS_INTERVAL_S = 5.0  # `track` without a terminal: at most one progress line this often


def load_params(path: str | None) -> TrackerParams:
    """The defaults, or the parameter file `path`; a bad file is a UserError (one sentence)."""
    from tracker.params import TrackerParams

    try:
        return TrackerParams() if path is None else TrackerParams.from_file(path)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def writable(path: str | Path, in_place: bool = False) -> Path:
    """`path`, checked to be writable before the work that fills it (see output_problem)."""
    from tracker.io.outpath import output_problem

    problem = output_problem(Path(path), in_place)
    if problem is not None:
        raise UserError(f"cannot write {path}: {problem}.")
    return Path(path)


def write_text(path: Path, text: str) -> None:
    """Write a text output; a failure (a full disk, say) is one sentence, not a traceback."""
    try:
        path.write_text(text)
    except OSError as exc:
        raise UserError(f"cannot write {path} ({exc.strerror or exc}); check the folder.") from None


class ProgressLines:
    """Progress as plain lines, at most one every `interval_s`, for a stream that is no terminal
    (a log file, CI, a pipe): a long run shows it is alive without a bar's carriage returns."""

    def __init__(self, total: int, stream: TextIO, interval_s: float) -> None:
        self.total, self.stream, self.interval_s = total, stream, interval_s
        self.done = 0
        self.start = self.last = time.monotonic()

    def __call__(self, result: FrameResult, seconds: float) -> None:
        from tracker.io.text import significant

        self.done += 1
        now = time.monotonic()
        if now - self.last < self.interval_s:
            return
        self.last = now
        rate = self.done / max(now - self.start, 1e-9)
        left = (self.total - self.done) / rate
        left_text = f"{left:.0f} s" if left < 120 else f"{left / 60:.0f} min"
        print(f"frame {self.done}/{self.total} ({result.estimate.status}), {significant(rate, 2)} frames/s, "
              f"about {left_text} left", file=self.stream, flush=True)


@contextlib.contextmanager
def frame_progress(total: int, quiet: bool) -> Iterator[Callable[[FrameResult, float], None] | None]:
    """`track`'s per-frame callback: a bar on a terminal, ProgressLines on any other stderr,
    none when quiet."""
    if quiet:
        yield None
    elif sys.stderr.isatty():
        from tqdm import tqdm

        with tqdm(total=total, unit="frame", file=sys.stderr) as bar:

            def draw(result: FrameResult, seconds: float) -> None:
                bar.set_postfix(status=result.estimate.status, hyp=result.diagnostics.n_hypotheses,
                                refresh=False)
                bar.update(1)

            yield draw
    else:
        yield ProgressLines(total, sys.stderr, PROGRESS_INTERVAL_S)


def _cmd_track(args: argparse.Namespace) -> None:
    import numpy as np

    from tracker.io.recording import load_recording
    from tracker.io.results import save_result
    from tracker.io.text import significant
    from tracker.track import find_setup, track_as_set_up

    out = writable(args.out)
    floor_csv = writable(args.floor_frame, in_place=True) if args.floor_frame else None
    params = load_params(args.params)
    rec = load_recording(args.recording)
    setup = find_setup(rec, params, args.camera)
    if setup is not None:
        print(f"camera {setup.height_m:.2f} m above the floor, tilted {setup.tilt_deg:.1f} deg, "
              f"rolled {setup.roll_deg:.1f} deg")
    if floor_csv is not None and setup is None:  # said before tracking, not after
        why = "none was found in the first frames" if args.camera == "auto" else "--camera upright skips it"
        raise UserError(f"--floor-frame needs the floor: {why}.")
    with frame_progress(len(rec), args.quiet) as progress:
        result = track_as_set_up(rec, params, setup, on_frame=progress)
    save_result(out, result)
    fps = len(result) / max(float(result.frame_seconds.sum()), 1e-9)
    print(f"wrote {out}: {len(result)} frames at {significant(fps)} frames/s")
    if not np.isfinite(result.joints).all(axis=(1, 2)).any():
        print(f"warning: no person found in any of the {len(result)} frames: check the camera set-up "
              "(--camera), the depth range (preprocess.min_range_m, max_range_m) or that the recording "
              "shows a person", file=sys.stderr)
    if floor_csv is not None and setup is not None:
        from tracker.track import floor_frame_csv

        write_text(floor_csv, floor_frame_csv(rec, result, setup))
        print(f"wrote {floor_csv}: joints in the floor frame "
              "(y up, origin on the floor below the camera)")


def _cmd_batch(args: argparse.Namespace) -> int:
    """Exit status 1 when any recording failed (each said on stderr), else 0."""
    from tracker.batch import BatchError
    from tracker.batch.run import dask_client, run_batch
    from tracker.batch.sources import find_jobs

    if args.workers is not None and args.scheduler is not None:
        raise UserError("give --workers (a local cluster) or --scheduler (an existing one), not both.")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: give a whole number of at least 1.")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; name a folder for the results.")
    params = load_params(args.params)
    try:
        jobs = find_jobs(args.sources, out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create {out} ({exc.strerror or exc}); check the path.") from None
        writable(out / "summary.json")
        rows = run_batch(jobs, out, params, lambda: dask_client(args.workers, args.scheduler), args.camera,
                         args.quiet)
    except BatchError as exc:
        raise UserError(str(exc)) from None
    failed = sum(r["outcome"] == "failed" for r in rows)
    print(f"wrote {out / 'summary.csv'} and summary.json: {len(rows) - failed} of {len(rows)} recordings"
          + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0


def _cmd_evaluate(args: argparse.Namespace) -> None:
    if args.markers:
        from tracker.evaluate.markers import run_evaluate_markers

        print(run_evaluate_markers(args.result, args.recording, args.fit_frames, args.json))
        return
    from tracker.evaluate.joints import run_evaluate

    print(run_evaluate(args.result, args.recording, args.json))


def _cmd_convert(args: argparse.Namespace) -> None:
    from tracker.io.formats.convert import convert

    writable(args.out)
    meta = convert(args.source, args.out, args.format, args.intrinsics, args.depth_scale, args.fps,
                   args.sensor)
    print(f"wrote {args.out} from {meta['format']} {args.source} at {meta['fps']:.2f} fps")


def _cmd_export(args: argparse.Namespace) -> None:
    import numpy as np

    from tracker.io.recording import load_recording
    from tracker.io.results import load_result

    result = load_result(args.result)
    suffix = {"bvh": ".bvh", "csv": ".csv", "gltf": ".glb"}[args.format]
    out = writable(args.out or Path(args.result).with_suffix(suffix), in_place=True)
    times = None
    fps = args.fps
    if args.recording is not None:
        rec = load_recording(args.recording)
        if len(rec) != len(result):
            raise UserError(f"the result has {len(result)} frames but {args.recording} has {len(rec)}; "
                            "pass the recording that was tracked.")
        times = rec.timestamps - rec.timestamps[0]
        fps = fps or rec.fps
    elif fps is not None:
        times = np.arange(len(result)) / fps
    try:
        if args.format == "csv":
            from tracker.io.export.csv import result_csv

            out.write_text(result_csv(result, times))
        else:
            from tracker.io.export.pose import animation_poses

            poses = animation_poses(result, fps or DEFAULT_EXPORT_FPS)
            if args.format == "bvh":
                from tracker.io.export.bvh import write_bvh

                write_bvh(out, poses)
            else:
                from tracker.io.export.gltf import write_glb

                write_glb(out, poses)
    except OSError as exc:
        raise UserError(f"cannot write {out} ({exc.strerror}); check the folder.") from None
    print(f"wrote {out}")


def _cmd_detect(args: argparse.Namespace) -> None:
    from tracker.io.recording import load_recording
    from tracker.observe.detect import DetectorError, detect_recording, load_detector
    from tracker.params import TrackerParams

    rec = load_recording(args.recording)
    try:
        model = load_detector()
    except DetectorError as exc:
        raise UserError(str(exc)) from None
    out = detect_recording(rec, model, work_width=TrackerParams().work_width)  # as tracking sees them
    if args.json:
        print(json.dumps(out))
        return
    for i, dets in enumerate(out["frames"]):
        found = ", ".join(
            f"{d['label']} {d['score']:.2f} at ({d['position'][0]:+.2f}, {d['position'][1]:+.2f}, "
            f"{d['position'][2]:.2f}) m"
            for d in dets
        )
        print(f"frame {i}: {found or 'nothing'}")


def _cmd_camera(args: argparse.Namespace) -> None:
    from tracker.io.recording import load_recording
    from tracker.io.results import load_result
    from tracker.observe.camera_setup import estimate_setup
    from tracker.track import floor_frame_csv

    rec = load_recording(args.recording)
    result = load_result(args.result) if args.result else None
    if result is not None:
        out = writable(args.out or Path(args.result).with_suffix(".floor.csv"), in_place=True)
    setup = estimate_setup(rec, args.frames)
    if setup is None:
        raise UserError(f"no floor found in {args.recording}; "
                        "the set-up needs the floor and the person in view.")
    print(f"camera {setup.height_m:.3f} m above the floor, tilted {setup.tilt_deg:+.2f} deg down, "
          f"roll {setup.roll_deg:+.2f} deg (from {setup.frames} frames)")  # fmt: skip
    if result is not None:
        if len(result) != len(rec):
            raise UserError(f"the result has {len(result)} frames but {args.recording} has {len(rec)}; "
                            "pass the recording that was tracked.")
        write_text(out, floor_frame_csv(rec, result, setup))
        print(f"wrote {out}: joints in the floor frame (x right, y up, z towards the camera, metres)")


def _cmd_info(args: argparse.Namespace) -> None:
    from tracker.io.recording import load_recording

    for path in args.recordings:
        rec = load_recording(path)
        t, h, w = rec.depth.shape
        valid = float((rec.depth > 0).mean())
        gt = "with" if rec.gt_joints is not None else "without"
        print(
            f"{path}: {t} frames {w}x{h} at {rec.fps:.1f} fps, valid {valid:.2f}, {gt} ground truth"
        )


class UserError(Exception):
    """A problem with the user's input, reported as one sentence."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    track = sub.add_parser(
        "track", help="track a recording, write a result .npz",
        description="Track a recording and write one result row per frame. The output paths are "
        "checked before tracking starts. A run that finds nobody in any frame still writes its "
        "result and exits 0, with a warning line on stderr.")  # fmt: skip
    track.add_argument("recording")
    track.add_argument("--out", required=True, help="result file to write")
    track.add_argument("--params", help="parameter JSON (any subset of the tree)")
    track.add_argument("--quiet", action="store_true",
                       help=f"no progress (a bar on a terminal, else a line at most every "
                            f"{PROGRESS_INTERVAL_S:.0f} s)")
    track.add_argument("--camera", choices=("auto", "upright"), default="auto",
                       help="auto: find the floor in the first frames and track a camera mounted "
                            "sideways or upside down as if upright; upright: take the images as they are")
    track.add_argument("--floor-frame", metavar="CSV",
                       help="also write the joints in the floor frame "
                            "(y up, origin on the floor below the camera)")
    track.set_defaults(func=_cmd_track)

    batch = sub.add_parser(
        "batch", help="track many recordings on a Dask cluster, with a summary",
        description="Track every recording in the sources (recordings, folders searched for them, "
        "or files convert reads, converted on the way) into one result per recording in --out "
        "(NAME.result.npz, as track writes), and write summary.csv and summary.json there. A "
        "recording already tracked from the same input with the same parameters is skipped, so a "
        "stopped batch resumes; one that fails is reported and the others go on (exit status "
        "1).")  # fmt: skip
    batch.add_argument("sources", nargs="+", metavar="SRC")
    batch.add_argument("--out", required=True, metavar="DIR", help="folder for the results and summary")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="a local cluster of N worker processes (default: one per core)")
    batch.add_argument("--scheduler", metavar="ADDRESS",
                       help="use the Dask scheduler at ADDRESS (tcp://host:8786) instead; its "
                            "workers must see the same paths")
    batch.add_argument("--params", help="parameter JSON (any subset of the tree)")
    batch.add_argument("--camera", choices=("auto", "upright"), default="auto", help="as for track")
    batch.add_argument("--quiet", action="store_true", help="no progress, only a line per recording")
    batch.set_defaults(func=_cmd_batch)

    ev = sub.add_parser("evaluate", help="joint errors of a result against ground truth")
    ev.add_argument("result")
    ev.add_argument("recording")
    ev.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    ev.add_argument("--markers", action="store_true",
                    help="score against the recording's gt_markers (converted Stanford data) instead")
    ev.add_argument("--fit-frames", type=int, default=25,
                    help="--markers: frames used to fit each marker's offset from its body part")
    ev.set_defaults(func=_cmd_evaluate)

    conv = sub.add_parser("convert", help="convert a camera dataset into a recording .npz")
    conv.add_argument("source", help="a folder of 16-bit depth PNGs, a *.cal.bin, a seq_*.bin or a "
                      "UTD-MHAD *_depth.mat file (its *_skeleton.mat found beside it)")
    conv.add_argument("--out", required=True, help="recording file to write")
    conv.add_argument("--format", choices=("png", "stanford-tof", "stanford-eval", "utd-mhad"),
                      help="the source's format (default: from its name)")
    conv.add_argument("--intrinsics", help="PNG: fx,fy,cx,cy in pixels, or a JSON file with them")
    conv.add_argument("--depth-scale", type=float,
                      help="PNG: millimetres per unit (default 1; 0.2 where a TUM depth.txt is found)")
    conv.add_argument("--fps", type=float, help="frame rate, replacing the source's own times")
    conv.add_argument("--sensor", help="PNG: the sensor's name for meta")
    conv.set_defaults(func=_cmd_convert)

    exp = sub.add_parser("export", help="write a result as BVH, CSV or animated glTF (.glb)")
    exp.add_argument("result")
    exp.add_argument("--format", choices=("bvh", "csv", "gltf"), required=True)
    exp.add_argument("--out", help="file to write (default: the result's name with .bvh/.csv/.glb)")
    exp.add_argument("--recording", help="the tracked recording, for frame times and rate")
    exp.add_argument("--fps", type=float, help="frame rate (default: the recording's, else 25)")
    exp.set_defaults(func=_cmd_export)

    det = sub.add_parser("detect", help="head/hand/foot detections per frame")
    det.add_argument("recording")
    det.add_argument("--json", action="store_true", help="one JSON object (the contract's form)")
    det.set_defaults(func=_cmd_detect)

    cam = sub.add_parser("camera", help="where the camera stands: floor, height, tilt and roll")
    cam.add_argument("recording")
    cam.add_argument("--frames", type=int, default=5, help="frames with a floor to estimate from")
    cam.add_argument("--result", help="a track result of the recording")
    cam.add_argument("--out", help="CSV of the result's joints in the floor frame")
    cam.set_defaults(func=_cmd_camera)

    info = sub.add_parser("info", help="check recordings and print what they hold")
    info.add_argument("recordings", nargs="+")
    info.set_defaults(func=_cmd_info)

    return parser


def main(argv: list[str] | None = None) -> int:
    from tracker.evaluate.joints import EvaluationError
    from tracker.io.export.pose import ExportError
    from tracker.io.formats import FormatError
    from tracker.io.recording import RecordingError
    from tracker.io.results import ResultError
    from tracker.likelihood.render import OpenGLUnavailable

    args = build_parser().parse_args(argv)
    try:
        status = args.func(args)
    except (UserError, RecordingError, ResultError, EvaluationError, OpenGLUnavailable, FormatError,
            ExportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return status or 0


if __name__ == "__main__":
    sys.exit(main())
