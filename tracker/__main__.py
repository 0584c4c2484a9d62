"""Command line: `python -m tracker {track,evaluate,detect,generate,info,bench,convert,export} ...`.

Errors a user can cause end as one sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MIN_CAMERA_HEIGHT_M = 0.2  # `track --camera auto` takes a floor found nearer than this for none
DEFAULT_MOTION_DIR = REPO.parent / "shared" / "motion"
DEFAULT_EXPORT_FPS = 25.0  # the Stanford ToF rate, used when neither --fps nor --recording says


def _cmd_generate(args: argparse.Namespace) -> None:
    from tracker.synth import BUNDLED, generate

    names = list(BUNDLED) if args.bundled or not args.name else args.name
    unknown = [n for n in names if n not in BUNDLED]
    if unknown:
        raise UserError(f"unknown recording {unknown[0]!r}; choose from {', '.join(BUNDLED)}")
    motion_dir = Path(args.motion_dir)
    if not motion_dir.is_dir():
        raise UserError(
            f"motion folder {motion_dir} not found; pass --motion-dir with the BVH clips"
        )
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = out_dir / f"{name}.npz"
        meta = generate(BUNDLED[name], motion_dir, path, backend=args.backend)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) from {meta['clip']}")


def _load_params(path: str | None):
    from tracker.params import TrackerParams

    if path is None:
        return TrackerParams()
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise UserError(f"cannot read parameters {path}: {exc.strerror}") from None
    try:
        return TrackerParams.from_json(text)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None


def _variant(text: str) -> tuple[str, dict]:
    """`NAME=JSON` of `bench association --variant` -> (name, evidence changes), checked."""
    from tracker.bench_association import variant_params
    from tracker.params import TrackerParams

    name, sep, changes = text.partition("=")
    try:
        value = json.loads(changes) if sep else None
    except json.JSONDecodeError as exc:
        raise UserError(f"--variant {text!r}: not JSON after '=': {exc.msg}") from None
    if not name or not isinstance(value, dict):
        raise UserError(f"--variant {text!r}: give NAME={{\"evidence_parameter\": value, ...}}")
    try:
        variant_params(TrackerParams(), value)
    except (KeyError, ValueError, TypeError) as exc:
        raise UserError(f"--variant {text!r}: {exc}") from None
    return name, value


def _cmd_track(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from tracker.recording import load_recording
    from tracker.results import save_result
    from tracker.track import track_recording

    params = _load_params(args.params)
    rec = load_recording(args.recording)
    setup = None
    if args.camera == "auto":
        from tracker.camera_setup import estimate_setup

        setup = estimate_setup((rec.frame(i) for i in range(len(rec))), params=params.preprocess)
        if setup is not None and setup.height_m < MIN_CAMERA_HEIGHT_M:
            setup = None  # a "floor" at the camera is some other surface, or noise
        if setup is not None:
            print(f"camera {setup.height_m:.2f} m above the floor, tilted {setup.tilt_deg:.1f} deg, "
                  f"rolled {setup.roll_deg:.1f} deg")
    with tqdm(total=len(rec), unit="frame", disable=args.quiet or None, file=sys.stderr) as bar:

        def progress(result, seconds: float) -> None:
            bar.set_postfix(status=result.status, hyp=result.n_hypotheses, refresh=False)
            bar.update(1)

        if setup is not None and setup.quarter_turns:
            from tracker.camera_setup import track_with_setup

            result = track_with_setup(rec, params, setup, on_frame=progress)
        else:
            result = track_recording(rec, params, on_frame=progress)
    save_result(args.out, result)
    fps = len(result) / max(float(result.frame_seconds.sum()), 1e-9)
    print(f"wrote {args.out}: {len(result)} frames at {fps:.2f} frames/s")
    if args.floor_frame:
        if setup is None:
            raise UserError("--floor-frame needs the floor: none was found in the first frames")
        from tracker.camera_setup import floor_frame_csv

        Path(args.floor_frame).write_text(floor_frame_csv(rec, result, setup))
        print(f"wrote {args.floor_frame}: joints in the floor frame "
              "(y up, origin on the floor below the camera)")


def _cmd_evaluate(args: argparse.Namespace) -> None:
    if args.markers:
        from tracker.evaluate_markers import run_evaluate_markers

        print(run_evaluate_markers(args.result, args.recording, args.fit_frames, args.json))
        return
    from tracker.evaluate import run_evaluate

    print(run_evaluate(args.result, args.recording, args.json))


def _cmd_convert(args: argparse.Namespace) -> None:
    from tracker.formats import convert

    meta = convert(args.source, args.out, args.format, args.intrinsics, args.depth_scale, args.fps,
                   args.sensor)
    print(f"wrote {args.out} from {meta['format']} {args.source} at {meta['fps']:.2f} fps")


def _cmd_export(args: argparse.Namespace) -> None:
    import numpy as np

    from tracker.recording import load_recording
    from tracker.results import load_result

    result = load_result(args.result)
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
    suffix = {"bvh": ".bvh", "csv": ".csv", "gltf": ".glb"}[args.format]
    out = Path(args.out) if args.out else Path(args.result).with_suffix(suffix)
    try:
        if args.format == "csv":
            from tracker.export_csv import result_csv

            out.write_text(result_csv(result, times))
        else:
            from tracker.export_pose import animation_poses

            poses = animation_poses(result, fps or DEFAULT_EXPORT_FPS)
            if args.format == "bvh":
                from tracker.export_bvh import write_bvh

                write_bvh(out, poses)
            else:
                from tracker.export_gltf import write_glb

                write_glb(out, poses)
    except OSError as exc:
        raise UserError(f"cannot write {out} ({exc.strerror}); check the folder.") from None
    print(f"wrote {out}")


def _cmd_detect(args: argparse.Namespace) -> None:
    from tracker.detect import DetectorError, detect_recording, load_detector
    from tracker.recording import load_recording

    rec = load_recording(args.recording)
    try:
        model = load_detector()
    except DetectorError as exc:
        raise UserError(str(exc)) from None
    out = detect_recording(rec, model)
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


def _cmd_info(args: argparse.Namespace) -> None:
    from tracker.recording import load_recording

    for path in args.recordings:
        rec = load_recording(path)
        t, h, w = rec.depth.shape
        valid = float((rec.depth > 0).mean())
        gt = "with" if rec.gt_joints is not None else "without"
        print(
            f"{path}: {t} frames {w}x{h} at {rec.fps:.1f} fps, valid {valid:.2f}, {gt} ground truth"
        )


def _cmd_bench(args: argparse.Namespace) -> None:
    out_dir = Path(args.out_dir)
    if args.what == "render":
        from tracker.bench_render import run_render_bench

        result = run_render_bench(out_path=out_dir / "render.json", seconds_per_case=args.seconds)
    elif args.what == "scenes":
        from tracker.bench_scenes import run_scene_bench

        result = run_scene_bench(out_dir, _load_params(args.params), frames=args.frames,
                                 motion_dir=Path(args.motion_dir))
    elif args.what == "quality":
        from tracker.bench_quality import markdown, run_quality_bench

        result = run_quality_bench(out_dir / "quality", Path(args.motion_dir), _load_params(args.params))
        print(markdown(result))
    elif args.what == "association":
        from tracker.bench_association import run_association_bench
        from tracker.recording import load_recording

        if not args.recording:
            raise UserError("bench association needs --recording R.npz (with ground truth)")
        variants = dict(_variant(v) for v in args.variant) if args.variant else None
        recordings = {Path(r).stem: load_recording(r) for r in args.recording}
        result = run_association_bench(out_dir, _load_params(args.params), recordings, variants)
    elif args.what == "mesh":
        from tracker.bench_mesh import run_mesh_bench

        result = run_mesh_bench(out_dir)
    elif args.what == "speed":
        from tracker.bench_speed import run_speed_bench

        result = run_speed_bench(out_dir, _load_params(args.params), frames=args.frames,
                                 seconds=args.seconds,
                                 recordings=[Path(r) for r in args.recording] if args.recording else None)
    else:
        from tracker.bench_track import run_track_bench

        motion_dir = Path(args.motion_dir)
        if not motion_dir.is_dir():
            raise UserError(f"motion folder {motion_dir} not found; pass --motion-dir with the BVH clips")
        if args.merge:
            from tracker.bench_track import merge_compare

            result = merge_compare(out_dir, [Path(d) for d in args.merge])
        else:
            result = run_track_bench(motion_dir, out_dir, _load_params(args.params),
                                     seconds=args.clip_seconds, clips=args.clip, compare=args.compare,
                                     noise_seeds=args.noise_seeds)
    if args.json:
        print(json.dumps(result, indent=2))


class UserError(Exception):
    """A problem with the user's input, reported as one sentence."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    gen = sub.add_parser("generate", help="render synthetic recordings with ground truth")
    gen.add_argument("name", nargs="*", help="bundled recording names (default: all)")
    gen.add_argument("--bundled", action="store_true", help="regenerate every bundled recording")
    gen.add_argument("--out-dir", default=str(REPO / "recordings"))
    gen.add_argument("--motion-dir", default=str(DEFAULT_MOTION_DIR))
    gen.add_argument("--backend", choices=("gl", "ref"), default="gl")
    gen.set_defaults(func=_cmd_generate)

    track = sub.add_parser("track", help="track a recording, write a result .npz")
    track.add_argument("recording")
    track.add_argument("--out", required=True, help="result file to write")
    track.add_argument("--params", help="parameter JSON (any subset of the tree)")
    track.add_argument("--quiet", action="store_true", help="no progress bar")
    track.add_argument("--camera", choices=("auto", "upright"), default="auto",
                       help="auto: find the floor in the first frames and track a camera mounted "
                            "sideways or upside down as if upright; upright: take the images as they are")
    track.add_argument("--floor-frame", metavar="CSV",
                       help="also write the joints in the floor frame "
                            "(y up, origin on the floor below the camera)")
    track.set_defaults(func=_cmd_track)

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
    conv.add_argument("source", help="a folder of 16-bit depth PNGs, a *.cal.bin or a seq_*.bin file")
    conv.add_argument("--out", required=True, help="recording file to write")
    conv.add_argument("--format", choices=("png", "stanford-tof", "stanford-eval"),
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

    info = sub.add_parser("info", help="check recordings and print what they hold")
    info.add_argument("recordings", nargs="+")
    info.set_defaults(func=_cmd_info)

    bench = sub.add_parser("bench", help="benchmarks that print and write JSON")
    bench.add_argument("what", choices=("render", "track", "speed", "scenes", "quality", "association",
                                        "mesh"))
    bench.add_argument("--out-dir", default=str(REPO / "bench_results"))
    bench.add_argument("--seconds", type=float, default=1.5, help="render: time per measured case")
    bench.add_argument("--frames", type=int, default=20,
                       help="speed: frames of each recording; scenes: frames per scene")
    bench.add_argument("--recording", action="append",
                       help="speed: a recording to use (repeatable; default: the bundled ones); "
                            "association: a recording with ground truth (repeatable, required)")
    bench.add_argument("--variant", action="append", metavar="NAME=JSON",
                       help="association: evidence parameters to replay, e.g. "
                            "'passes3={\"climb_passes\": 3}' (repeatable; default: the default "
                            "and three changes tried before)")
    bench.add_argument("--clip-seconds", type=float, default=4.0, help="track: length of each recording")
    bench.add_argument("--clip", action="append", help="track: only this clip (file stem); repeatable")
    bench.add_argument("--params", help="track: parameter JSON")
    bench.add_argument("--compare", action="store_true",
                       help="track: model-based against combined on every recording, and a plot")
    bench.add_argument("--noise-seeds", type=int, default=1, metavar="K",
                       help="track: render each clip K times, each with its own sensor noise")
    bench.add_argument("--merge", nargs="+", metavar="DIR",
                       help="track: combine the --compare runs written to these --out-dir folders")
    bench.add_argument("--motion-dir", default=str(DEFAULT_MOTION_DIR))
    bench.add_argument("--json", action="store_true", help="also print the JSON")
    bench.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    from tracker.evaluate import EvaluationError
    from tracker.export_pose import ExportError
    from tracker.formats import FormatError
    from tracker.recording import RecordingError
    from tracker.render import OpenGLUnavailable
    from tracker.results import ResultError

    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (UserError, RecordingError, ResultError, EvaluationError, OpenGLUnavailable, FormatError,
            ExportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
