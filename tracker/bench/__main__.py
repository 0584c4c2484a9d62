"""Development tooling's command line: `python -m tracker.bench {generate,render,track,speed,...} ...`.

`generate` renders the synthetic recordings (with ground truth) from the motion clips; the others
are the benchmarks, each printing a table, writing JSON under --out-dir and replacing its own
stamped section of docs/benchmarks.md (not with --no-docs). Errors a user can cause end as one
sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from tracker.__main__ import UserError, load_params
from tracker.bench.report import DOCS_BENCHMARKS, DocsTarget
from tracker.io.recording import RecordingError
from tracker.params import TrackerParams

REPO = Path(__file__).resolve().parents[2]
DEFAULT_MOTION_DIR = REPO.parent / "shared" / "motion"
BENCHMARKS = ("render", "track", "speed", "scenes", "quality", "association", "mesh", "kinect",
              "detect-kinect", "batch")
DEFAULT_KINECT_DIR = REPO.parent / "shared" / "realdata" / "utd_mhad_s1"
KINECT_CONFIGS = ("ICP solver", "hill climb, combined (default)")


def _cmd_generate(args: argparse.Namespace) -> None:
    from tracker.bench.synth import BUNDLED, generate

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


def _variant(text: str) -> tuple[str, dict]:
    """`NAME=JSON` of `bench association --variant` -> (name, evidence changes), checked."""
    from tracker.bench.association import variant_params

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


def _docs(args: argparse.Namespace) -> DocsTarget | None:
    """Where the run's tables go: docs/benchmarks.md (or --docs), stamped with this command."""
    if args.no_docs:
        return None
    return DocsTarget(Path(args.docs), "python -m tracker.bench " + shlex.join(args.argv))


def _cmd_bench(args: argparse.Namespace) -> None:
    """Run the benchmark `args.what`; print its JSON with --json."""
    out_dir = Path(args.out_dir)
    docs = _docs(args)
    if args.what == "render":
        from tracker.bench.render import run_render_bench

        result = run_render_bench(out_path=out_dir / "render.json", seconds_per_case=args.seconds, docs=docs)
    elif args.what == "scenes":
        from tracker.bench.scenes import run_scene_bench

        result = run_scene_bench(out_dir, load_params(args.params), frames=args.frames,
                                 motion_dir=Path(args.motion_dir), docs=docs)
    elif args.what == "quality":
        from tracker.bench.quality import markdown, run_quality_bench

        result = run_quality_bench(out_dir / "quality", Path(args.motion_dir), load_params(args.params),
                                   docs=docs)
        print(markdown(result))
    elif args.what == "association":
        from tracker.bench.association import run_association_bench
        from tracker.io.recording import load_recording

        if not args.recording:
            raise UserError("bench association needs --recording R.npz (with ground truth)")
        variants = dict(_variant(v) for v in args.variant) if args.variant else None
        recordings = {Path(r).stem: load_recording(r) for r in args.recording}
        result = run_association_bench(out_dir, load_params(args.params), recordings, variants, docs=docs)
    elif args.what == "mesh":
        from tracker.bench.mesh import run_mesh_bench

        result = run_mesh_bench(out_dir, docs=docs)
    elif args.what == "kinect":
        from tracker.bench.kinect import run_kinect_bench
        from tracker.bench.speed import CONFIGS, _merged

        names = args.config or list(KINECT_CONFIGS)
        unknown = sorted(set(names) - set(CONFIGS))
        if unknown:
            raise UserError(f"--config {unknown[0]!r}: choose from {', '.join(repr(c) for c in CONFIGS)}")
        folder = Path(args.kinect_dir)
        if not (folder / "Depth").is_dir():
            raise UserError(f"no UTD-MHAD Depth folder under {folder}; pass --kinect-dir")
        base = load_params(args.params).to_dict()
        configs = {n: TrackerParams.from_dict(_merged(base, CONFIGS[n])) for n in names}
        result = run_kinect_bench(folder, out_dir / "kinect", configs, args.frames, args.clip, docs=docs)
    elif args.what == "detect-kinect":
        from tracker.bench.detect_kinect import run_detect_kinect_bench
        from tracker.observe.detect import DetectorError

        folder = Path(args.kinect_dir)
        if not (folder / "Depth").is_dir():
            raise UserError(f"no UTD-MHAD Depth folder under {folder}; pass --kinect-dir")
        if args.every < 1:
            raise UserError(f"--every {args.every}: give a whole number of at least 1")
        if args.skeleton_lag is not None and args.skeleton_lag < 0:
            raise UserError(f"--skeleton-lag {args.skeleton_lag}: give a whole number of at least 0")
        model = Path(args.model) if args.model else None
        if model is not None and not model.is_file():
            raise UserError(f"--model {model}: no such file (a detector.yml.gz with its .json beside it)")
        try:
            result = run_detect_kinect_bench(folder, out_dir / "detect_kinect", args.every, args.clip, model,
                                             docs=docs, lag=args.skeleton_lag)
        except (DetectorError, FileNotFoundError) as exc:
            raise UserError(str(exc)) from None
    elif args.what == "batch":
        from tracker.batch.run import ClusterError
        from tracker.bench.batch import run_batch_bench

        counts = tuple(args.workers or (1, 2))
        if min(counts) < 1 or args.copies < 1 or args.rounds < 1 or args.frames < 1:
            raise UserError("--workers, --copies, --rounds and --frames take whole numbers of at least 1")
        try:
            result = run_batch_bench(out_dir, load_params(args.params), frames=args.frames,
                                     copies=args.copies, rounds=args.rounds, worker_counts=counts, docs=docs)
        except ClusterError as exc:
            raise UserError(str(exc)) from None
    elif args.what == "speed":
        from tracker.bench.speed import CONFIGS, run_speed_bench

        unknown = sorted(set(args.config or []) - set(CONFIGS))
        if unknown:
            raise UserError(f"--config {unknown[0]!r}: choose from {', '.join(repr(c) for c in CONFIGS)}")

        result = run_speed_bench(out_dir, load_params(args.params), frames=args.frames,
                                 seconds=args.seconds, configs=args.config,
                                 recordings=[Path(r) for r in args.recording] if args.recording else None,
                                 docs=docs)
    else:
        from tracker.bench.track import run_track_bench

        motion_dir = Path(args.motion_dir)
        if not motion_dir.is_dir():
            raise UserError(f"motion folder {motion_dir} not found; pass --motion-dir with the BVH clips")
        if args.merge:
            from tracker.bench.track import merge_compare

            result = merge_compare(out_dir, [Path(d) for d in args.merge], docs=docs)
        else:
            result = run_track_bench(motion_dir, out_dir, load_params(args.params),
                                     seconds=args.clip_seconds, clips=args.clip, compare=args.compare,
                                     noise_seeds=args.noise_seeds, docs=docs)
    if args.json:
        print(json.dumps(result, indent=2))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m tracker.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)

    gen = sub.add_parser("generate", help="render synthetic recordings with ground truth")
    gen.add_argument("name", nargs="*", help="bundled recording names (default: all)")
    gen.add_argument("--bundled", action="store_true", help="regenerate every bundled recording")
    gen.add_argument("--out-dir", default=str(REPO / "recordings"))
    gen.add_argument("--motion-dir", default=str(DEFAULT_MOTION_DIR))
    gen.add_argument("--backend", choices=("gl", "ref"), default="gl")
    gen.set_defaults(func=_cmd_generate)

    options = argparse.ArgumentParser(add_help=False)
    options.add_argument("--out-dir", default=str(REPO / "bench_results"))
    options.add_argument("--seconds", type=float, default=1.5, help="render: time per measured case")
    options.add_argument("--frames", type=int, default=20,
                       help="speed, batch: frames of each recording; scenes: frames per scene; kinect: "
                            "per sequence")
    options.add_argument("--workers", action="append", type=int, metavar="N",
                         help="batch: a local cluster of N workers (repeatable; default: 1 and 2)")
    options.add_argument("--copies", type=int, default=1, metavar="K",
                         help="batch: copies of each bundled recording tracked per run")
    options.add_argument("--rounds", type=int, default=2,
                         help="batch: runs of every worker count, taking turns")
    options.add_argument("--recording", action="append",
                       help="speed: a recording to use (repeatable; default: the bundled ones); "
                            "association: a recording with ground truth (repeatable, required)")
    options.add_argument("--config", action="append", metavar="NAME",
                         help="speed, kinect: only this tracker configuration (repeatable; default: "
                              "all; kinect: the solver and the hill climb)")
    options.add_argument("--variant", action="append", metavar="NAME=JSON",
                       help="association: evidence parameters to replay, e.g. "
                            "'passes3={\"climb_passes\": 3}' (repeatable; default: the default "
                            "and three changes tried before)")
    options.add_argument("--clip-seconds", type=float, default=4.0, help="track: length of each recording")
    options.add_argument("--clip", action="append",
                         help="track: only this clip (file stem); kinect, detect-kinect: only this "
                              "sequence (e.g. a1); repeatable")
    options.add_argument("--kinect-dir", default=str(DEFAULT_KINECT_DIR),
                         help="kinect, detect-kinect: the UTD-MHAD folder (Depth/, Skeleton/)")
    options.add_argument("--every", type=int, default=3, metavar="N",
                         help="detect-kinect: score every N-th frame of each sequence")
    options.add_argument("--skeleton-lag", type=int, metavar="N",
                         help="detect-kinect: compare depth frame i with skeleton frame i - N (default: "
                              "each sequence's lag, found from its arm joints and depth)")
    options.add_argument("--model", metavar="YML",
                         help="detect-kinect: this detector (detector.yml.gz with its .json beside it) "
                              "instead of the shipped one")
    options.add_argument("--params", help="parameter JSON (track, batch and others)")
    options.add_argument("--compare", action="store_true",
                       help="track: model-based against combined on every recording, and a plot")
    options.add_argument("--noise-seeds", type=int, default=1, metavar="K",
                       help="track: render each clip K times, each with its own sensor noise")
    options.add_argument("--merge", nargs="+", metavar="DIR",
                       help="track: combine the --compare runs written to these --out-dir folders")
    options.add_argument("--motion-dir", default=str(DEFAULT_MOTION_DIR))
    options.add_argument("--json", action="store_true", help="also print the JSON")
    options.add_argument("--no-docs", action="store_true",
                         help="do not write the tables into the benchmarks file (for trial or partial runs)")
    options.add_argument("--docs", default=str(DOCS_BENCHMARKS), metavar="MD",
                         help="the benchmarks file whose section this run replaces (default: %(default)s)")
    for name in BENCHMARKS:
        sub.add_parser(name, parents=[options], help=f"the {name} benchmark").set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        args.func(args)
    except (UserError, RecordingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
