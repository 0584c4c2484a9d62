"""The debugger on a live source (`python -m app --live replay|realsense`): track the newest frame,
show it with its latency and the frames dropped, record the camera into a recording.

Three threads, as in the recorded debugger: the source's own reading thread (tracker.io.sources:
a small queue that drops the oldest frame), a tracking worker that always takes the newest frame
and owns the Tracker (and its OpenGL context), and one drawing thread, the only writer of the
scene and panels, which sends the newest tracked frame inside `server.atomic()`. A frame the
tracker could not take in time is dropped; a result the drawing thread could not send before the
next one came is not shown.

Latency is measured on the server, per drawn frame: from the frame's arrival from the device
(`Frame.received`) to its messages being queued for the page's websocket, in three parts (waiting
for the tracker, tracking, drawing). The network and the browser's own drawing come on top.

Recording ("Start recording" / "Stop recording") keeps every frame the device delivers, also the
dropped ones (tracker.io.capture), and saves them as `recordings/live-<date>-<time>.npz`; choosing
that file under "Open a recording" switches the page to the recorded debugger to step through it.
"""

from __future__ import annotations

import math
import os
import statistics
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import viser

from app.debugger import RECORDINGS, STATIC, Debugger, viewpoint
from app.gui import ParamControls
from app.panels import Panels
from app.scene import COLOUR_MODES, LAYERS, DrawOptions, MeshCache, SceneLayers
from app.session import WORKER_NICENESS, ResultStore, Session, Stored
from tracker.io.capture import FrameCapture, timestamped_path
from tracker.io.recording import Frame, Recording, RecordingError, load_recording
from tracker.io.sources import LiveSource, SourceError, replay_source
from tracker.params import TrackerParams
from tracker.smoothing import JointSmoother
from tracker.tracker import Tracker

LIVE_KINDS = ("replay", "realsense")
KEEP_RESULTS = 150  # tracked frames the plots span
LATENCY_WINDOW = 30  # drawn frames the shown latency is the median of
LIVE_CHOICE = "(live source)"


@dataclass(frozen=True)
class LiveInput:
    """A started live source and what a recording of it says about itself (its `meta`)."""

    source: LiveSource
    name: str
    meta: dict[str, Any]


def open_live(kind: str, recording: str | Path | None = None, fps: float | None = None) -> LiveInput:
    """Start the live source `kind`: "replay" plays `recording` as a camera, looping, at its own
    rate or `fps`; "realsense" opens the first RealSense camera. SourceError or RecordingError,
    one sentence, when it cannot start."""
    if kind == "replay":
        if recording is None:
            raise SourceError("--live replay needs a recording to play.")
        if fps is not None and not fps > 0:
            raise SourceError(f"the replay's rate must be above 0 frames/s, not {fps}.")
        rec = load_recording(recording)
        own = rec.fps if math.isfinite(rec.fps) else 1.0  # one frame has no rate: one a second
        rate = fps or own
        name = f"replay of {Path(recording).name}"
        meta = {"sensor": str(rec.meta.get("sensor", "unknown")), "fps": rate,
                "source": f"live capture of a {name}"}  # fmt: skip
        speed = rate / own
        return LiveInput(replay_source(rec, speed=speed, loop=True), name, meta)
    if kind == "realsense":
        from tracker.io.realsense import realsense_source

        source = realsense_source()
        return LiveInput(source, "RealSense", {"sensor": "Intel RealSense", "fps": 30.0,
                                               "source": "live capture of a RealSense camera"})  # fmt: skip
    raise SourceError(f"unknown live source {kind!r}; use one of {', '.join(LIVE_KINDS)}.")


@dataclass(frozen=True, eq=False)
class LiveFrame:
    """The `number`-th tracked live frame and when (time.monotonic()) the tracker took it and
    finished it."""

    number: int
    frame: Frame
    stored: Stored
    picked: float
    tracked: float


@dataclass(frozen=True)
class Latency:
    """Seconds from a frame's arrival to its messages queued for the page, and the three parts."""

    total: float
    waiting: float
    tracking: float
    drawing: float


class LiveTracker:
    """Tracks the newest frame of a live source, one after another, on a worker thread.

    `latest` is the newest tracked frame; `store` the recent results (for the plots); `error`
    says why tracking stopped, if it did; `on_result` is called after each frame. Parameters
    are read between frames, so `set_params` needs no lock. While `paused`, frames are taken and
    dropped untracked (a recording still gets them all, and the CPU is free for it).
    """

    def __init__(self, source: LiveSource, params: TrackerParams, on_result: Callable[[], None]) -> None:
        self.source, self._params, self._on_result = source, params, on_result
        self.store = ResultStore(0)
        self.latest: LiveFrame | None = None
        self.busy_index: int | None = None
        self.tracked = 0  # frames tracked so far
        self.paused = False
        self.skipped = 0  # frames taken and dropped while paused
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-tracker", daemon=True)
        self._thread.start()

    @property
    def params(self) -> TrackerParams:
        return self._params

    def set_params(self, params: TrackerParams) -> None:
        """New settings, from the next frame taken on."""
        self._params = params

    def close(self, timeout: float = 5.0) -> None:
        """Stop after the current frame (waiting up to `timeout` s for it)."""
        self._stop.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        try:  # tracking yields the CPU to serving the page, as the recorded session's worker does
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICENESS)
        except (AttributeError, OSError):
            pass
        tracker: Tracker | None = None
        try:
            smoother: JointSmoother | None = None
            while not self._stop.is_set():
                frame = self.source.latest(timeout=0.2)
                if frame is None:
                    if self.source.ended:
                        self.error = "the live source ended"
                        return
                    continue
                if self.paused:
                    self.skipped += 1
                    continue
                picked = time.monotonic()
                params = self._params
                if tracker is None:
                    tracker = Tracker(params)
                elif tracker.params != params:
                    tracker.set_params(params)
                if smoother is None or smoother.strength != params.smoothing:
                    smoother = JointSmoother(params.smoothing)
                self.busy_index = frame.index
                t0 = time.perf_counter()
                result = tracker.step(frame)
                seconds = time.perf_counter() - t0
                self.busy_index = None
                stored = Stored(result, seconds, params, smoother.update(result.estimate.joints, frame.time))
                self.store.put(stored)
                kept = self.store.items()
                if len(kept) > KEEP_RESULTS:
                    self.store.drop_before(kept[-KEEP_RESULTS].result.estimate.index)
                self.tracked += 1
                self.latest = LiveFrame(self.tracked, frame, stored, picked, time.monotonic())
                self._on_result()
        except SourceError as exc:
            self.error = str(exc)
        except Exception as exc:  # shown on the page; the traceback goes to the console
            traceback.print_exc()
            self.error = f"tracking stopped: {type(exc).__name__}: {exc}"
        finally:
            if tracker is not None:
                tracker.close()


@dataclass
class LayerControls:
    """The "Layers" folder: what the scene shows (ground truth is left out: a camera has none)."""

    boxes: dict[str, viser.GuiInputHandle] = field(default_factory=dict)

    @classmethod
    def build(cls, gui: viser.GuiApi, on_change: Callable[[], None]) -> LayerControls:
        controls = cls()
        with gui.add_folder("Layers"):
            for layer in LAYERS:
                if layer != "ground truth":
                    controls.boxes[layer] = gui.add_checkbox(layer, True)
            controls.boxes["cloud colour"] = gui.add_dropdown("cloud colour", COLOUR_MODES,
                                                              initial_value="depth")  # fmt: skip
            controls.boxes["mesh opacity"] = gui.add_slider("mesh opacity", min=0.1, max=1.0, step=0.05,
                                                            initial_value=1.0)  # fmt: skip
            controls.boxes["hypotheses shown"] = gui.add_slider("hypotheses shown", min=1, max=64, step=1,
                                                                initial_value=16)  # fmt: skip
        for box in controls.boxes.values():
            box.on_update(lambda _: on_change())
        return controls

    def options(self) -> DrawOptions:
        b = self.boxes
        visible = {layer: layer in b and bool(b[layer].value) for layer in LAYERS}
        return DrawOptions(visible=visible, colour_mode=str(b["cloud colour"].value),
                           n_hypotheses=int(b["hypotheses shown"].value),
                           mesh_opacity=float(b["mesh opacity"].value))  # fmt: skip


class LiveDebugger:
    """The web debugger on a live source; switches to the recorded debugger when a recording is
    opened (`playback` is that Debugger from then on). It sends at most `max_fps` frames a second
    to the page, whatever the tracker's rate (a page drawing in software keeps up with few)."""

    def __init__(self, server: viser.ViserServer, live: LiveInput, params: TrackerParams, *,
                 recordings_dir: Path = RECORDINGS, static_dir: Path = STATIC, fine_mesh: bool = True,
                 max_fps: float = 25.0) -> None:  # fmt: skip
        self.server, self.live, self.max_fps = server, live, max_fps
        self.recordings_dir, self.static_dir, self.fine_mesh = recordings_dir, static_dir, fine_mesh
        self.playback: Debugger | None = None
        self.latencies: deque[Latency] = deque(maxlen=LATENCY_WINDOW)
        self.capture: FrameCapture | None = None
        self.saved: list[Path] = []
        self._saving: threading.Thread | None = None
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._closed = False
        self._aimed = False
        self.meshes = MeshCache(fine_mesh)
        server.scene.set_up_direction("+z")
        server.gui.configure_theme(control_width="medium", show_share_button=False)
        server.gui.main_panel.dock_right()
        self.scene = SceneLayers(server, live.source.intrinsics, self.meshes)
        self.panels = Panels(server, has_truth=False)
        self.tracker = LiveTracker(live.source, params, self._wake.set)
        self._build_gui()
        self.options = self.layers.options()
        self._thread = threading.Thread(target=self._run, name="live-drawing", daemon=True)
        self._thread.start()

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Live"):
            self.live_text = gui.add_markdown(f"**live: {self.live.name}**")
            self.track_box = gui.add_checkbox("track", True, hint="off: frames are dropped untracked, "
                                              "leaving the CPU to the camera and a recording")  # fmt: skip
            self.start_button = gui.add_button("Start recording", icon=viser.Icon.PLAYER_RECORD,
                                               hint="keep every frame the camera delivers, from now on")
            self.stop_button = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP, disabled=True,
                                              hint=f"save the frames kept to {self.recordings_dir}")
            self.capture_text = gui.add_markdown("")
        self.layers = LayerControls.build(gui, self._options_changed)
        self.params_gui = ParamControls(self.server, lambda: self.tracker.params, self.set_params,
                                        self.static_dir)  # fmt: skip
        with gui.add_folder("Open a recording"):
            self.recording_dropdown = gui.add_dropdown(
                "recording", self._recording_choices(), initial_value=LIVE_CHOICE,
                hint="step through a recording (a saved capture, say); this ends the live view",
            )  # fmt: skip
        self.track_box.on_update(lambda _: setattr(self.tracker, "paused", not self.track_box.value))
        self.start_button.on_click(lambda _: self.start_recording())
        self.stop_button.on_click(lambda _: self.stop_recording())
        self.recording_dropdown.on_update(lambda _: self._recording_chosen())

    def _recording_choices(self) -> tuple[str, ...]:
        return (LIVE_CHOICE, *sorted(p.name for p in self.recordings_dir.glob("*.npz")))

    def _options_changed(self) -> None:
        self.options = self.layers.options()
        self._wake.set()

    def set_params(self, params: TrackerParams) -> None:
        self.tracker.set_params(params)

    # --- recording ---------------------------------------------------------------------

    def start_recording(self) -> None:
        """Keep every frame the source delivers from now on."""
        with self._lock:
            if self.capture is not None or self.playback is not None:
                return
            self.capture = FrameCapture(self.live.source.intrinsics, self.live.meta)
            self.live.source.tap = self.capture.add
            self.start_button.disabled, self.stop_button.disabled = True, False
            self.capture_text.content = "recording…"

    def stop_recording(self) -> Path | None:
        """Stop keeping frames and save them (on a thread of its own); returns where to."""
        with self._lock:
            capture, self.capture = self.capture, None
            if capture is None:
                return None
            self.live.source.tap = None
            self.start_button.disabled, self.stop_button.disabled = False, True
            self.recordings_dir.mkdir(parents=True, exist_ok=True)
            path = timestamped_path(self.recordings_dir)
            self.capture_text.content = f"saving {len(capture)} frames to `{path.name}`…"
            self._saving = threading.Thread(target=self._save, args=(capture, path), name="save-capture",
                                            daemon=True)  # fmt: skip
            self._saving.start()
        return path

    def _save(self, capture: FrameCapture, path: Path) -> None:
        try:
            capture.save(path)
        except RecordingError as exc:
            self.capture_text.content = f"**⚠ {exc}**"
            return
        self.saved.append(path)
        full = " (stopped at the size limit)" if capture.full else ""
        self.capture_text.content = (f"saved `{path.name}`: {len(capture)} frames{full}; open it under "
                                     "“Open a recording” to step through")  # fmt: skip
        if self.playback is None:
            self.recording_dropdown.options = self._recording_choices()

    # --- switching to a recording -------------------------------------------------------

    def _recording_chosen(self) -> None:
        name = str(self.recording_dropdown.value)
        if name == LIVE_CHOICE or self.playback is not None:
            return
        try:
            recording = load_recording(self.recordings_dir / name)
        except RecordingError as exc:
            self.capture_text.content = f"**⚠ {exc}**"
            return
        self.open_recording(recording)

    def open_recording(self, recording: Recording) -> Debugger:
        """End the live view (saving a recording in progress) and show `recording` in the recorded
        debugger, paused on its first frame."""
        self._stop_live()
        params = self.tracker.params
        with self._lock:
            self.server.gui.reset()
            self.scene.remove()
            self.playback = Debugger(
                self.server, Session(recording, params), recordings_dir=self.recordings_dir,
                static_dir=self.static_dir, fine_mesh=self.fine_mesh, autoplay=False,
            )  # fmt: skip
        return self.playback

    def _stop_live(self) -> None:
        """Stop drawing, tracking (without waiting for the frame being tracked) and the source."""
        self.stop_recording()
        if self._saving is not None:
            self._saving.join()
        self._closed = True
        self._wake.set()
        self._thread.join(5.0)
        self.tracker.close(timeout=0.0)
        self.live.source.close()

    def close(self, wait_s: float = 30.0) -> None:
        """Stop everything (the server is the caller's to stop), saving a recording in progress."""
        if self.playback is not None:
            self.playback.close(wait_s)
            return
        self._stop_live()
        self.tracker.close(wait_s)

    # --- drawing thread -----------------------------------------------------------------

    def _run(self) -> None:
        drawn: tuple | None = None
        last_stats = next_draw = 0.0
        while not self._closed:
            self._wake.wait(min(0.25, max(0.0, next_draw - time.monotonic())) or 0.25)
            self._wake.clear()
            latest = self.tracker.latest
            with self._lock:
                if self._closed:
                    return
                try:
                    key = (None if latest is None else latest.number, self.options, self.meshes.version)
                    if latest is not None and key != drawn and time.monotonic() >= next_draw:
                        first = drawn is None or drawn[0] != latest.number
                        drawn = key
                        next_draw = time.monotonic() + 1.0 / self.max_fps
                        self._draw(latest, measure=first)
                    now = time.monotonic()
                    if now - last_stats > 0.5:
                        last_stats = now
                        with self.server.atomic():
                            self.panels.update_plots(self.tracker.store, None)
                            self.panels.stats.content = self.stats_line()
                except Exception:  # a frame that cannot be drawn must not stop the view
                    traceback.print_exc()

    def _draw(self, latest: LiveFrame, measure: bool) -> None:
        frame, stored = latest.frame, latest.stored
        if not self._aimed:
            self._aimed = True
            position, look_at = viewpoint(frame)
            self.server.initial_camera.position = position
            self.server.initial_camera.look_at = look_at
            self.server.initial_camera.up = (0.0, 0.0, 1.0)
        with self.server.atomic():
            self.scene.draw(frame, stored, self.options)
            self.panels.show_frame(frame, stored, 0)
            self.panels.frame_text.content = (f"**live frame {frame.index}** · t = {frame.time:.2f} s · "
                                              f"{stored.result.estimate.status}")  # fmt: skip
        done = time.monotonic()
        if measure and frame.received is not None:
            self.latencies.append(Latency(done - frame.received, latest.picked - frame.received,
                                          latest.tracked - latest.picked, done - latest.tracked))  # fmt: skip

    def latency(self) -> Latency | None:
        """The median of each part over the last LATENCY_WINDOW drawn frames (None before one)."""
        recent = list(self.latencies)
        if not recent:
            return None
        return Latency(*(statistics.median(getattr(x, part) for x in recent)
                         for part in ("total", "waiting", "tracking", "drawing")))  # fmt: skip

    def stats_line(self) -> str:
        """Latency, frames dropped, the tracker's rate, what the worker does, the recording."""
        source, tracker = self.live.source, self.tracker
        read, dropped = source.frames_read, source.dropped + tracker.skipped
        lat = self.latency()
        latency = "latency -" if lat is None else (
            f"latency **{lat.total * 1000:.0f} ms** (waiting {lat.waiting * 1000:.0f} · tracking "
            f"{lat.tracking * 1000:.0f} · drawing {lat.drawing * 1000:.0f}; median of the last "
            f"{len(self.latencies)}, arrival to sent)"
        )  # fmt: skip
        share = f" ({100.0 * dropped / read:.0f}%)" if read else ""
        recent = tracker.store.items()[-10:]
        fps = len(recent) / sum(s.seconds for s in recent) if recent else 0.0
        if tracker.error is not None:
            worker = f"⚠ {tracker.error}"
        elif tracker.busy_index is not None and tracker.latest is None:
            worker = f"starting on frame {tracker.busy_index}"
        elif tracker.paused:
            worker = f"{tracker.tracked} tracked, paused"
        else:
            worker = f"{tracker.tracked} tracked"
        capture = self.capture
        recording = "" if capture is None else f" · ● recording {len(capture)} frames"
        return (f"{latency} · dropped **{dropped}** of {read} frames{share} · tracker "
                f"{fps:.1f} fps · {worker}{recording}")  # fmt: skip
