"""`python -m app [RECORDING] [--host 127.0.0.1] [--port 8080] [--live replay|realsense]`: the live
debugger in the browser.

Tracks the recording (a bundled one when none is given) in a background worker while the page
shows the depth point cloud, the fitted body, the hypotheses and the detections; the tracker's
parameters can be changed while it runs. With --live it tracks a camera (or a recording played
as one) instead, newest frame first. Serves on loopback only unless --host says otherwise;
works offline (the viewer ships inside the viser wheel).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from app.debugger import RECORDINGS, STATIC

if TYPE_CHECKING:
    from tracker.params import TrackerParams

DEFAULT_RECORDING = RECORDINGS / "walk.npz"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m app", description=__doc__.split("\n\n")[1])
    p.add_argument("recording", nargs="?", default=str(DEFAULT_RECORDING),
                   help=f"recording .npz (default: {DEFAULT_RECORDING.relative_to(RECORDINGS.parent)})")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: loopback only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--params", help="tracker parameters JSON to start with (see python -m tracker track)")
    p.add_argument("--fps", type=float, default=None,
                   help="playback rate, or with --live replay the camera's (default: the recording's)")
    p.add_argument("--paused", action="store_true", help="start paused on the first frame")
    p.add_argument("--coarse-mesh", action="store_true",
                   help="show the tracking mesh instead of building the finer display mesh (saves ~15 s CPU)")
    p.add_argument("--out-dir", default=str(STATIC), help="where exports go (default: static/)")
    p.add_argument("--live", choices=("replay", "realsense"),
                   help="track a live source instead: 'replay' plays RECORDING as a camera (looping, at its "
                        "own rate), 'realsense' reads a RealSense camera (pip install 'tofmocap[realsense]')")
    return p.parse_args(argv)


def debugger_params(text: str | None) -> TrackerParams:
    """The debugger tracks with the ICP solver (fast enough to watch at the recording's rate)
    unless the parameters name a search method; otherwise as `python -m tracker track` does."""
    from tracker.params import TrackerParams

    params = TrackerParams.from_json(text) if text is not None else TrackerParams()
    named = text is not None and "method" in (json.loads(text).get("search") or {})
    return params if named else params.replace_path("search.method", "icp")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from tracker.io.recording import RecordingError, load_recording

    try:
        params = debugger_params(Path(args.params).read_text() if args.params else None)
        if args.live:
            from app.live import open_live

            live = open_live(args.live, args.recording, args.fps)
        else:
            recording = load_recording(args.recording)
    except OSError as exc:
        print(f"error: cannot read parameters file '{args.params}' ({exc.strerror}); check the path.",
              file=sys.stderr)  # fmt: skip
        return 2
    except (RecordingError, ValueError) as exc:  # SourceError is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import viser

    from app.debugger import Debugger
    from app.live import LiveDebugger
    from app.session import Session

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    if args.live:
        debugger: Debugger | LiveDebugger = LiveDebugger(
            server, live, params, fine_mesh=not args.coarse_mesh, static_dir=Path(args.out_dir)
        )
        what = f"live {live.name}"
    else:
        debugger = Debugger(
            server, Session(recording, params), fine_mesh=not args.coarse_mesh, autoplay=not args.paused,
            fps=args.fps, static_dir=Path(args.out_dir),
        )  # fmt: skip
        what = args.recording
    print(f"serving {what} at http://{args.host}:{server.get_port()}", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # stop cleanly on kill as on Ctrl-C
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        # Exiting: a frame still being tracked (an automatic start takes tens of seconds on a
        # busy machine) need not finish; the worker thread ends with the process.
        debugger.close(wait_s=2.0)
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
