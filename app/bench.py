"""`python -m app.bench [RECORDING] [--frames N] [--out FILE]`: what showing one frame costs the server.

Tracks the first N frames with fast settings, then, with every layer on (point cloud coloured by
residual, mesh, skeleton, ground truth, the best 16 hypotheses, detections, camera and floor) and the
panel images, measures over repeated passes through the stored frames:

- draw: the playback thread's time for one frame, computing every array and queueing its
  messages inside `whole_frame` (app.delivery; what holds up playback);
- encode: turning that frame's messages into one websocket payload the way viser's sender does
  for each client (msgpack of the metadata, zstd, buffers appended), read from viser's message
  buffer (a private structure: this is a measurement, not part of the app);
- playback: frames per second a Debugger shows while playing the stored frames at the
  recording's rate, with a headless Chromium connected when /usr/bin/chromium exists;
- GUI round trip while tracking: the whole recording tracked with the default parameters (the
  automatic start, then frame after frame; timed once the first frame is in, so that new frames
  reach the page meanwhile) while a headless Chromium ticks the "point cloud"
  checkbox again and again (the first two rounds not counted); milliseconds from the click in the
  page to the page holding the cloud hidden (or shown) again, median and 95th percentile: what a
  person feels; a 1280x800 page and a 640x400 one in turn (Chromium draws WebGL in software here,
  so the page's size shows how much of the time is the browser drawing).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import viser
import zstandard

from app.debugger import RECORDINGS, Debugger
from app.delivery import whole_frame
from app.panels import Panels
from app.scene import LAYERS, DrawOptions, MeshCache, SceneLayers
from app.session import Session
from tracker.io.recording import Recording, load_recording, save_recording
from tracker.params import TrackerParams

# Quick tracking to have frames to show (the server is measured, not the tracker): no body fit,
# no limb restarts at the start nor recovery of lost limbs, one pass.
FAST = {"init": {"fit_body": False, "limb_restarts": 0},
        "search": {"max_passes": 1, "max_hypotheses": 400, "recover_px": 0}}
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync",
]  # fmt: skip


def save_first_frames(recording: Recording, n: int, path: Path) -> Path:
    """Write the first `n` frames of a recording (with its ground truth) as a recording of their own:
    a short input for measurements and tests."""
    save_recording(path, recording.depth[:n], recording.intrinsics, recording.timestamps[:n], recording.meta,
                   gt_joints=None if recording.gt_joints is None else recording.gt_joints[:n],
                   gt_joint_names=recording.gt_joint_names)  # fmt: skip
    return path


def free_port() -> int:
    """A TCP port nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def encode_seconds(messages: list) -> tuple[float, int]:
    """Seconds and bytes to encode `messages` into one payload as viser's per-client sender does."""
    t0 = time.perf_counter()
    buffers: list[memoryview] = []
    serialised = tuple(m.as_serializable_dict(buffers) for m in messages)
    inner = msgspec.msgpack.encode({"messages": serialised, "timestampSec": 0.0,
                                    "binaryBufferLengths": tuple(b.nbytes for b in buffers)})  # fmt: skip
    compressed = zstandard.ZstdCompressor(level=1).compress(inner)
    payload = b"".join([compressed, *buffers])
    return time.perf_counter() - t0, len(payload)


def measure_draw(server: viser.ViserServer, session: Session, passes: int,
                 hypotheses: int) -> dict[str, float]:  # fmt: skip
    """Median and 90th percentile draw and encode cost of one frame with every layer on; the first
    pass (each result drawn for the first time, nothing cached) is reported on its own too."""
    rec = session.recording
    scene = SceneLayers(server, rec.intrinsics, MeshCache(fine=False))
    panels = Panels(server, rec.gt_joints is not None)
    options = DrawOptions(visible={layer: True for layer in LAYERS}, colour_mode="residual",
                          n_hypotheses=hypotheses)  # fmt: skip
    buffer = server._websock_server.get_message_buffer()
    draw, encode, sizes = [], [], []
    stored = session.store.items()
    for _ in range(passes):
        for s in stored:
            frame = rec.frame(s.result.estimate.index)
            first = buffer.message_counter
            t0 = time.perf_counter()
            with whole_frame(server):
                scene.draw(frame, s, options)
                panels.show_frame(frame, s, len(rec))
            draw.append(time.perf_counter() - t0)
            with buffer.buffer_lock:
                messages = [m for i, m in buffer.message_from_id.items() if i >= first]
            seconds, size = encode_seconds(messages)
            encode.append(seconds)
            sizes.append(size)
    scene.remove()
    panels.remove()
    ms = np.array(draw) * 1000.0
    return {
        "hypotheses_shown": hypotheses,
        "draw_ms_median": float(np.median(ms)), "draw_ms_p90": float(np.percentile(ms, 90)),
        "first_draw_ms_median": float(np.median(ms[: len(stored)])),
        "encode_ms_median": float(np.median(encode) * 1000.0),
        "bytes_per_frame": int(statistics.median(sizes)),
        "frames_timed": len(draw),
    }  # fmt: skip


@contextlib.contextmanager
def chromium_page(server: viser.ViserServer, ready_js: str, timeout_ms: int) -> Iterator[Any]:
    """A headless Chromium page (1280x800, a fresh profile) on the server, once `ready_js` holds."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        browser = p.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 800},
        )  # fmt: skip
        try:
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            page.wait_for_function(ready_js, timeout=timeout_ms)
            yield page
        finally:
            browser.close()


def measure_playback(server: viser.ViserServer, session: Session, seconds: float) -> float:
    """Frames per second shown while playing stored frames (a browser watching when possible)."""
    debugger = Debugger(server, session, fine_mesh=False, autoplay=True)
    try:
        if CHROMIUM.exists():
            with chromium_page(server, "window.__viserSceneTree !== undefined", 60000):
                time.sleep(seconds)
                fps = debugger.playback_fps()
        else:
            time.sleep(seconds)
            fps = debugger.playback_fps()
    finally:
        debugger.close()
    return fps


# In the page: tick a layer's checkbox and wait until the page holds that layer's new visibility.
ROUND_TRIP_JS = """async ([label, node]) => {
  const tag = [...document.querySelectorAll("label")].find(l => l.textContent.trim() === label);
  const box = document.getElementById(tag.htmlFor);
  const shown = () => window.__viserSceneTree.getState()[node]?.visibility !== false;
  const before = shown(), t0 = performance.now();
  box.click();
  return await new Promise(done => {
    const poll = () => shown() !== before ? done(performance.now() - t0)
      : performance.now() - t0 > 20000 ? done(null) : setTimeout(poll, 5);
    poll();
  });
}"""


WARM_UP = 2  # round trips not counted
# The page draws in software here, so its size weighs: the usual window, and a small one.
VIEWPORTS = ((1280, 800), (640, 400))


def measure_gui_round_trip(recording: Recording, trials: int) -> dict[str, float]:
    """GUI round trip (ms) in a headless Chromium while the recording is being tracked, on a
    server of its own (a second Debugger on one server would add a second set of controls)."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    session = Session(recording, TrackerParams())
    debugger = Debugger(server, session, fine_mesh=False, autoplay=True)
    latencies: dict[tuple[int, int], list[float]] = {size: [] for size in VIEWPORTS}
    try:
        with chromium_page(server, "'/world/cloud' in (window.__viserSceneTree?.getState() ?? {})",
                           120000) as page:  # fmt: skip
            page.get_by_text("point cloud", exact=True).wait_for(timeout=60000)
            # Timed while frames stream in: past the automatic start, when the page is idle.
            session.wait_for(1, 600)
            before = len(session.store)
            rng = np.random.default_rng(0)
            for trial in range(WARM_UP + trials):  # the first ones meet the page's own start-up work
                for size in VIEWPORTS:  # in turn, so both sizes meet the same phases of tracking
                    page.set_viewport_size({"width": size[0], "height": size[1]})
                    page.evaluate(ROUND_TRIP_JS, ["point cloud", "/world/cloud"])  # after the resize's redraw
                    time.sleep(float(rng.uniform(0.1, 0.4)))
                    ms = page.evaluate(ROUND_TRIP_JS, ["point cloud", "/world/cloud"])
                    if trial >= WARM_UP:
                        latencies[size].append(float("inf") if ms is None else float(ms))
                    time.sleep(float(rng.uniform(0.1, 0.4)))
        tracked = len(session.store) - before
    finally:
        debugger.close(wait_s=2.0)
        server.stop()
    out: dict[str, float] = {"gui_trials": trials, "frames_tracked_meanwhile": tracked}
    for (w, h), ms in latencies.items():
        suffix = "" if (w, h) == VIEWPORTS[0] else f"_{w}x{h}"
        out[f"gui_round_trip_ms_median{suffix}"] = float(np.median(ms))
        out[f"gui_round_trip_ms_p95{suffix}"] = float(np.percentile(ms, 95))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("recording", nargs="?", default=str(RECORDINGS / "walk.npz"))
    p.add_argument("--frames", type=int, default=8, help="frames to track and cycle through (default 8)")
    p.add_argument("--passes", type=int, default=12, help="passes through them for the timing (default 12)")
    p.add_argument("--hypotheses", type=int, default=16, help="hypotheses drawn per frame (default 16)")
    p.add_argument("--trials", type=int, default=12,
                   help="GUI round trips timed per page size while tracking (default 12)")
    p.add_argument("--out", help="also write the numbers to this JSON file")
    args = p.parse_args(argv)
    full = load_recording(args.recording)
    k = min(args.frames, len(full))
    with tempfile.TemporaryDirectory() as tmp:
        path = save_first_frames(full, k, Path(tmp) / "bench.npz")
        session = Session(load_recording(path), TrackerParams.from_dict(FAST))
        print(f"tracking {k} frames of {args.recording} ...", flush=True)
        if not session.wait_for(k, 600):
            print(f"error: tracking did not finish ({session.error})", file=sys.stderr)
            return 1
        server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        try:
            numbers = measure_draw(server, session, args.passes, args.hypotheses)
            numbers["playback_fps"] = measure_playback(server, session, 6.0)
        finally:
            session.close()
            server.stop()
    if CHROMIUM.exists() and args.trials > 0:
        print(f"timing {args.trials} GUI round trips while tracking ...", flush=True)
        numbers |= measure_gui_round_trip(full, args.trials)
    size = f"{full.intrinsics.width}x{full.intrinsics.height}"
    numbers.update(recording=str(args.recording), resolution=size, target_fps=full.fps)
    print(json.dumps(numbers, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(numbers, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
