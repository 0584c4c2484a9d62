"""`python -m app.soak [RECORDING] [--frames N] [--clients K] [--out FILE]`: a long playback run
through the server, watching its memory.

Tracks the first 8 frames of a recording once with fast settings, then shows frames N times in
a row through the debugger's own playback path (`Debugger.draw_now`: every layer on, point
cloud coloured by residual, the panels, plots and stats line), as fast as it goes, on a
loopback server with K websocket clients reading along (default none: no browser). 90,000
frames are an hour of playback at 25 frames/s. The process's resident memory is taken after a
warm-up and then at every tenth of the run; the exit status is 1 when it grew by more than
--max-growth-mb, or when viser's broadcast buffer (the messages a newly connecting tab is sent)
grew with the number of frames shown instead of staying bounded.

With clients connected, viser 1.1's message buffer wakes its asyncio.Event from the drawing
thread while the event loop may be adding a waiter to it, which now and then raises
"RuntimeError: deque mutated during iteration" in the middle of a frame; the debugger's playback
thread logs it and goes on, and the soak counts such errors (`draw_errors`) and goes on too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import viser

from app.bench import FAST, free_port, save_first_frames
from app.debugger import RECORDINGS, Debugger
from app.scene import COLOUR_MODES, LAYERS, DrawOptions
from app.session import Session
from app.wsclient import ViewerClient
from tracker.io.recording import load_recording
from tracker.params import TrackerParams

PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    """This process's resident set size in MB (Linux /proc)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE_BYTES / 1e6


def buffered_messages(server: viser.ViserServer) -> int:
    """Messages viser keeps for tabs that connect later (its private broadcast buffer)."""
    return len(server._websock_server.get_message_buffer().message_from_id)


def soak(debugger: Debugger, frames: int, clients: list[ViewerClient], warmup: int,
         checkpoints: int = 10) -> dict:  # fmt: skip
    """Show `frames` frames in a row (cycling through the stored ones) and sample the memory."""
    stored = [s.result.estimate.index for s in debugger.session.store.items()]
    server = debugger.server
    shown = 0
    samples: list[dict] = []
    errors: dict[str, int] = {}

    def show(count: int) -> None:
        nonlocal shown
        for _ in range(count):
            try:
                debugger.draw_now(stored[shown % len(stored)])
            except RuntimeError as exc:  # counted and survived, as the playback thread does
                errors[str(exc)] = errors.get(str(exc), 0) + 1
            shown += 1
            if clients and shown % 25 == 0:
                for client in clients:  # read what is waiting, as a tab keeping up would
                    while client.read(0.0):
                        pass

    def sample() -> None:
        samples.append({"frames": shown, "seconds": time.perf_counter() - started, "rss_mb": rss_mb(),
                        "buffered_messages": buffered_messages(server)})  # fmt: skip

    show(warmup)
    started = time.perf_counter()
    sample()
    received_at_warmup = [c.messages for c in clients]
    step = max(1, (frames - warmup) // checkpoints)
    while shown < frames:
        show(min(step, frames - shown))
        sample()
        print(f"{shown:>8} frames  rss {samples[-1]['rss_mb']:7.1f} MB  "
              f"buffered {samples[-1]['buffered_messages']:5d}", flush=True)  # fmt: skip
    seconds = samples[-1]["seconds"]
    for client in clients:  # what the server still holds for them, up to the last frame shown
        while client.read(1.0):
            pass
    return {
        "frames": shown,
        "warmup_frames": warmup,
        "clients": len(clients),
        "frames_per_second": (shown - warmup) / seconds if seconds > 0 else None,
        "rss_start_mb": samples[0]["rss_mb"],
        "rss_end_mb": samples[-1]["rss_mb"],
        "rss_peak_mb": max(s["rss_mb"] for s in samples),
        "rss_growth_mb": samples[-1]["rss_mb"] - samples[0]["rss_mb"],
        "buffered_messages_start": samples[0]["buffered_messages"],
        "buffered_messages_end": samples[-1]["buffered_messages"],
        "client_messages": [c.messages for c in clients],
        # Viser sends only the newest update of a scene node or control, so on a busy machine a
        # client is sent fewer messages than were drawn; these are those after the warm-up.
        "client_messages_after_warmup": [c.messages - n
                                         for c, n in zip(clients, received_at_warmup, strict=True)],
        "draw_errors": errors,
        "samples": samples,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("recording", nargs="?", default=str(RECORDINGS / "walk.npz"))
    p.add_argument("--frames", type=int, default=90_000, help="frames to show (default 90,000: an hour)")
    p.add_argument("--warmup", type=int, default=500, help="frames shown before the first sample")
    p.add_argument("--clients", type=int, default=0, help="websocket clients reading along (default 0)")
    p.add_argument("--max-growth-mb", type=float, default=50.0, help="allowed growth after warm-up")
    p.add_argument("--out", help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    if args.frames <= args.warmup:
        print(f"error: --frames ({args.frames}) must exceed --warmup ({args.warmup})", file=sys.stderr)
        return 2
    full = load_recording(args.recording)
    with tempfile.TemporaryDirectory() as tmp:
        path = save_first_frames(full, min(8, len(full)), Path(tmp) / "soak.npz")
        session = Session(load_recording(path), TrackerParams.from_dict(FAST))
        print(f"tracking {len(session.recording)} frames of {args.recording} ...", flush=True)
        if not session.wait_for(len(session.recording), 600):
            print(f"error: tracking did not finish ({session.error})", file=sys.stderr)
            return 1
        server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        debugger = Debugger(server, session, fine_mesh=False, autoplay=False, static_dir=Path(tmp))
        clients = [ViewerClient(server.get_port()) for _ in range(args.clients)]
        try:
            with debugger._lock:  # every layer on, the costliest colouring
                debugger.options = DrawOptions(visible={layer: True for layer in LAYERS},
                                               colour_mode=COLOUR_MODES[1])  # fmt: skip
            numbers = soak(debugger, args.frames, clients, args.warmup)
        finally:
            for client in clients:
                client.close()
            debugger.close()
            server.stop()
    numbers.update(recording=str(args.recording), max_growth_mb=args.max_growth_mb)
    bounded = numbers["buffered_messages_end"] <= 1.1 * numbers["buffered_messages_start"] + 50
    numbers["ok"] = numbers["rss_growth_mb"] <= args.max_growth_mb and bounded
    print(json.dumps({k: v for k, v in numbers.items() if k != "samples"}, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(numbers, indent=1) + "\n")
    return 0 if numbers["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
