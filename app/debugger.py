"""The debugger: one session on one viser server, its controls and the playback thread.

Threads: the session's worker tracks and fills the result store; one playback thread is the only
writer of the scene and the panels, so a frame's updates go out together inside
`app.delivery.whole_frame` (each frame reaches a page in one piece); viser's callbacks (any thread
of its pool) only change the wanted state and wake the playback thread. No thread waits for a
browser: viser queues messages per client and coalesces stale ones, so a slow client falls behind
on its own and the tracker never notices. All tabs share the server-wide scene and GUI, so they
see the same session, and a tab closing changes nothing.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import traceback
from collections import deque
from pathlib import Path

import numpy as np
import viser

from app.delivery import whole_frame
from app.export import replay_html, write_tracks
from app.gui import ParamControls
from app.legends import legend_html
from app.panels import Panels
from app.scene import COLOUR_MODES, LAYERS, DrawOptions, MeshCache, SceneLayers, detections_of, to_view
from app.session import Session
from app.timeline import HELP, UNTRACKED, progress, stale_frames, statuses, strip_html
from tracker.io.recording import Frame, Recording, RecordingError, gt_in_vocabulary, load_recording
from tracker.params import TrackerParams

REPO = Path(__file__).resolve().parents[1]
RECORDINGS = REPO / "recordings"
STATIC = REPO / "static"
MAX_HYPOTHESES_SHOWN = 64


def _assign(handle: object, prop: str, value: object) -> None:
    """Set a GUI property only when it changes: every assignment is a message to every page."""
    if getattr(handle, prop) != value:
        setattr(handle, prop, value)


def viewpoint(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """Viewer-frame camera position and target for a first look at the person in `frame`:
    behind, above and to the right of the sensor, aimed at the pelvis (or the nearer points)."""
    target = None
    if frame.gt_joints is not None and np.isfinite(frame.gt_joints[3]).all():
        target = frame.gt_joints[3].astype(np.float64)
    if target is None:
        valid = frame.depth > 0
        if valid.any():
            points = frame.intrinsics.backproject(frame.depth)[valid]
            near = points[points[:, 2] <= np.percentile(points[:, 2], 30)]
            target = np.median(near, axis=0).astype(np.float64)
        else:
            target = np.array([0.0, 0.0, 3.0])
    position = target + np.array([0.6, -0.5, -2.0])
    return to_view(position), to_view(target)


class Debugger:
    """The web debugger around one recording at a time."""

    def __init__(self, server: viser.ViserServer, session: Session, *, recordings_dir: Path = RECORDINGS,
                 static_dir: Path = STATIC, fine_mesh: bool = True, autoplay: bool = True,
                 fps: float | None = None) -> None:  # fmt: skip
        self.server = server
        self.recordings_dir, self.static_dir = recordings_dir, static_dir
        self._fps_override = fps
        self._lock = threading.RLock()  # the wanted state below, and drawing
        self._wake = threading.Event()
        self._closed = False
        self.frame_index = 0
        self.playing = autoplay
        self.options = DrawOptions(visible={layer: True for layer in LAYERS})
        self._drawn: tuple | None = None
        self._plotted: tuple | None = None
        self._statuses: tuple[tuple[int, int] | None, list[str]] = (None, [])
        self._last_stats = 0.0
        self._advances: deque[float] = deque(maxlen=30)
        self.meshes = MeshCache(fine_mesh)
        server.scene.set_up_direction("+z")
        # Software WebGL (a machine without a GPU) draws the page: shadows double its draw calls and
        # the environment map's lighting doubles the time a change takes to show (app.bench).
        server.scene.configure_default_lights(True, cast_shadow=False)
        server.scene.configure_environment_map(hdri=None)
        server.gui.configure_theme(control_width="medium", show_share_button=False)
        server.gui.main_panel.dock_right()  # with the views docked left, the scene sits between
        self.session = session
        recording = session.recording
        self._truth = None if recording.gt_joints is None else gt_in_vocabulary(recording)
        self.scene = SceneLayers(server, recording.intrinsics, self.meshes)
        self.panels = Panels(server, recording.gt_joints is not None)
        self._build_gui()
        self._aim_camera()
        self._thread = threading.Thread(target=self._run, name="playback", daemon=True)
        self._thread.start()

    @property
    def recording(self) -> Recording:
        return self.session.recording

    @property
    def fps(self) -> float:
        """Playback rate at speed 1: the recording's own unless overridden."""
        fps = self._fps_override or self.recording.fps
        return fps if np.isfinite(fps) and fps > 0 else 25.0

    def close(self, wait_s: float = 30.0) -> None:
        """Stop playback and tracking (the server is the caller's to stop), waiting up to
        `wait_s` for the frame being tracked."""
        self._closed = True
        self._wake.set()
        self._thread.join(5.0)
        self.session.close(wait_s)

    # --- GUI ---------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        n = len(self.recording)
        with gui.add_folder("Playback"):
            self.play_button = gui.add_button(
                "Pause" if self.playing else "Play",
                icon=viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY,
            )
            self.back_button = gui.add_button("Back", icon=viser.Icon.PLAYER_TRACK_PREV)
            self.step_button = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.frame_slider = gui.add_slider("Frame", min=0, max=n - 1, step=1, initial_value=0)
            self.timeline = gui.add_html(strip_html([UNTRACKED] * n, 0))
            self.progress_bar = gui.add_progress_bar(0.0, animated=True)
            self.progress_text = gui.add_markdown("")
            self.retrack_prompt = gui.add_markdown("", visible=False)
            self.speed_slider = gui.add_slider("Speed (x)", min=0.1, max=4.0, step=0.1, initial_value=1.0)
            self.loop_box = gui.add_checkbox("Loop", True)
            self.retrack_button = gui.add_button(
                "Re-track from here", icon=viser.Icon.REFRESH,
                hint="drop the results from this frame on and track again with the current parameters",
            )  # fmt: skip
            gui.add_markdown(HELP)
        with gui.add_folder("Layers"):
            self.layer_boxes = {layer: gui.add_checkbox(layer, True) for layer in LAYERS}
            self.colour_dropdown = gui.add_dropdown("cloud colour", COLOUR_MODES, initial_value="depth")
            self.opacity_slider = gui.add_slider("mesh opacity", min=0.1, max=1.0, step=0.05,
                                                 initial_value=1.0)  # fmt: skip
            self.k_slider = gui.add_slider(
                "hypotheses shown", min=1, max=MAX_HYPOTHESES_SHOWN, step=1, initial_value=16
            )
            with gui.add_folder("Colour legends", expand_by_default=False):
                self.legend = gui.add_html(legend_html(self.session.params.likelihood.truncation_m))
        self.params_gui = ParamControls(self.server, lambda: self.session.params, self.set_params,
                                        self.static_dir)  # fmt: skip
        with gui.add_folder("Recording and export"):
            self.recording_dropdown = gui.add_dropdown(
                "recording", self._recording_choices(), initial_value=self._recording_name()
            )
            self.export_button = gui.add_button("Export joints (CSV + .npz)", icon=viser.Icon.DOWNLOAD)
            self.replay_button = gui.add_button("Export HTML replay", icon=viser.Icon.DOWNLOAD)
            self.export_text = gui.add_markdown("")

        keys = (("Play / pause", "space", lambda: self.set_playing(not self.playing)),
                ("Step back", "arrowleft", lambda: self.step(-1)),
                ("Step", "arrowright", lambda: self.step(1)),
                ("First frame", "home", lambda: self.step(-len(self.recording))),
                ("Last frame", "end", lambda: self.step(len(self.recording))))  # fmt: skip
        for label, key, act in keys:  # viser's command palette binds the keys in the page
            gui.add_command(label, hotkey=key).on_trigger(lambda _, act=act: act())
        self.play_button.on_click(lambda _: self.set_playing(not self.playing))
        self.back_button.on_click(lambda _: self.step(-1))
        self.step_button.on_click(lambda _: self.step(1))
        self.frame_slider.on_update(lambda _: self.seek(int(self.frame_slider.value)))
        self.retrack_button.on_click(lambda _: self.retrack_here())
        for box in (*self.layer_boxes.values(), self.colour_dropdown, self.k_slider, self.opacity_slider):
            box.on_update(lambda _: self._options_changed())
        self.recording_dropdown.on_update(self._recording_chosen)
        self.export_button.on_click(lambda _: self.export_tracks())
        self.replay_button.on_click(lambda _: self.export_replay())

    def _recording_name(self) -> str:
        path = self.recording.path
        if path is None:
            return "(in memory)"
        try:
            return str(path.resolve().relative_to(self.recordings_dir.resolve()))
        except ValueError:
            return str(path)

    def _recording_choices(self) -> tuple[str, ...]:
        names = sorted(p.name for p in self.recordings_dir.glob("*.npz"))
        current = self._recording_name()
        return tuple(names if current in names else [current, *names])

    def _options_changed(self) -> None:
        with self._lock:
            self.options = DrawOptions(
                visible={layer: bool(box.value) for layer, box in self.layer_boxes.items()},
                colour_mode=str(self.colour_dropdown.value),
                n_hypotheses=int(self.k_slider.value),
                mesh_opacity=float(self.opacity_slider.value),
            )
        self._wake.set()

    # --- wanted state (any thread) ------------------------------------------------------

    def set_playing(self, playing: bool) -> None:
        with self._lock:
            self.playing = playing
            self.play_button.label = "Pause" if playing else "Play"
            self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY
        self._wake.set()

    def step(self, delta: int) -> None:
        """Pause and show the frame `delta` away (its stored result, or the raw cloud)."""
        with self._lock:
            if self.playing:
                self.set_playing(False)
            self.seek(self.frame_index + delta)

    def seek(self, index: int) -> None:
        with self._lock:
            self.frame_index = int(np.clip(index, 0, len(self.recording) - 1))
        self._wake.set()

    def draw_now(self, index: int) -> None:
        """Show frame `index` at once on the calling thread, through the same path as playback
        (scene, panels, plots, stats): for soak runs and scripts that cannot wait for its clock."""
        with self._lock:
            self.frame_index = int(np.clip(index, 0, len(self.recording) - 1))
            self._refresh(time.monotonic())

    def set_params(self, params: TrackerParams) -> None:
        """New parameters for the running tracker (from its next frame on)."""
        self.session.set_params(params)

    def retrack_here(self) -> None:
        """Track again from the shown frame with the current parameters."""
        with self._lock:
            self.session.retrack_from(self.frame_index)
        self._wake.set()

    def _recording_chosen(self, event: viser.GuiEvent) -> None:
        name = str(self.recording_dropdown.value)
        if name == self._recording_name():
            return
        path = Path(name) if Path(name).is_absolute() else self.recordings_dir / name
        try:
            recording = load_recording(path)
        except RecordingError as exc:
            self.export_text.content = f"**⚠ {exc}**"
            return
        self.open_recording(recording)

    def open_recording(self, recording: Recording) -> None:
        """Switch the session to another recording; the old worker finishes its frame and stops."""
        with self._lock:
            old = self.session
            self.session = Session(recording, old.params)
            self._truth = None if recording.gt_joints is None else gt_in_vocabulary(recording)
            self.scene.remove()
            self.scene = SceneLayers(self.server, recording.intrinsics, self.meshes)
            self.panels.remove()
            self.panels = Panels(self.server, recording.gt_joints is not None)
            self.frame_index = 0
            self.frame_slider.value = 0
            self.frame_slider.max = len(recording) - 1
            self.recording_dropdown.options = self._recording_choices()
            self.recording_dropdown.value = self._recording_name()
            self._drawn = None
            self._advances.clear()
            self._aim_camera()
        threading.Thread(target=old.close, name="close-session", daemon=True).start()
        self._wake.set()

    def _aim_camera(self) -> None:
        position, look_at = viewpoint(self.recording.frame(0))
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    # --- exports ------------------------------------------------------------------------

    def _stem(self) -> str:
        path = self.recording.path
        return path.stem if path is not None else "session"

    def export_tracks(self) -> tuple[Path, Path]:
        """Joint trajectories of every stored frame as CSV and as the contract's result file."""
        paths = write_tracks(self.session.store, self.recording, self.session.params, self.static_dir,
                             self._stem())  # fmt: skip
        self.export_text.content = "wrote " + ", ".join(f"`{p}`" for p in paths)
        return paths

    def export_replay(self) -> Path:
        """A standalone HTML replay of the stored frames (the live view runs through them too)."""
        with self._lock:
            frames = [s.result.estimate.index for s in self.session.store.items()] or [self.frame_index]
            html = replay_html(self.server, lambda i: self._draw(i, replay=True), frames, 1.0 / self.fps)
            self._drawn = None
        self._wake.set()
        self.static_dir.mkdir(parents=True, exist_ok=True)
        path = self.static_dir / f"{self._stem()}_replay.html"
        path.write_text(html)
        self.export_text.content = f"wrote `{path}` ({len(frames)} frames)"
        return path

    # --- playback thread ----------------------------------------------------------------

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._closed:
            wait = max(0.0, next_tick - time.monotonic()) if self.playing else 0.1
            if wait > 0:
                self._wake.wait(min(wait, 0.1))
                self._wake.clear()
            with self._lock:
                now = time.monotonic()
                if not self.playing:
                    next_tick = now
                elif now >= next_tick:
                    self._advance(now)
                    period = 1.0 / (self.fps * float(self.speed_slider.value))
                    # Catch up after a short stall (keeps the rate), skip ahead after a long one.
                    next_tick = max(next_tick + period, now - 3 * period)
                try:
                    self._refresh(now)
                except Exception:  # a frame that cannot be drawn must not stop playback
                    traceback.print_exc()

    def _advance(self, now: float) -> None:
        """Move to the next frame when it is stored; wait while the tracker has not reached it."""
        n = len(self.recording)
        following = self.frame_index + 1
        if following >= n:
            if not self.loop_box.value:
                self.set_playing(False)
                return
            following = 0
        if following in self.session.store or self.session.error is not None:
            self.frame_index = following
            self._advances.append(now)

    def _refresh(self, now: float) -> None:
        stored = self.session.store.get(self.frame_index)
        key = (id(self.session), self.frame_index, None if stored is None else id(stored), self.options,
               self.meshes.version)  # fmt: skip
        if key != self._drawn:
            self._drawn = key  # before drawing: a frame that fails is not retried in a loop
            self._draw(self.frame_index)
        # Plots, progress and the timeline's colours twice a second (at once for a paused view).
        if now - self._last_stats > 0.5 or (not self.playing and self._plotted != key):
            self._last_stats, self._plotted = now, key
            with whole_frame(self.server):
                self.panels.update_plots(self.session.store, self._truth, self.frame_index)
                self.panels.stats.content = self.stats_line(now)
                self._update_progress()
                self._update_timeline()

    def _update_progress(self) -> None:
        session = self.session
        items = session.store.items()
        percent, line = progress(items, len(self.recording), session.busy_index, session.starting)
        _assign(self.progress_bar, "value", round(percent, 1))
        _assign(self.progress_bar, "visible", percent < 100.0)
        _assign(self.progress_text, "content", line)
        stale = stale_frames(items, session.params)
        prompt = "" if not stale else (
            f"**⟳ parameters changed** after {len(stale)} frames were tracked ({stale[0]}-{stale[-1]}): "
            f"**Re-track from here** redoes the frames from the shown one on with the new ones")  # fmt: skip
        _assign(self.retrack_prompt, "content", prompt)
        _assign(self.retrack_prompt, "visible", bool(stale))
        _assign(self.retrack_button, "color", "orange" if stale else None)
        _assign(self.legend, "content", legend_html(session.params.likelihood.truncation_m))

    def _update_timeline(self) -> None:
        store = self.session.store
        if self._statuses[0] != (id(store), store.version):
            self._statuses = ((id(store), store.version), statuses(store, len(self.recording)))
        _assign(self.timeline, "content", strip_html(self._statuses[1], self.frame_index))

    def _draw(self, index: int, replay: bool = False) -> None:
        """Send one frame: every layer, the images, the frame line and slider, as one update."""
        frame = self.recording.frame(index)
        stored = self.session.store.get(index)
        options = dataclasses.replace(self.options, cloud_stride=2) if replay else self.options
        with whole_frame(self.server):
            self.scene.draw(frame, stored, options)
            if not replay:
                on = options.visible
                self.panels.show_frame(frame, stored, len(self.recording), on["skeleton"], on["detections"])
                self.frame_slider.value = index
                self._update_timeline()

    def playback_fps(self, now: float | None = None) -> float:
        """Frames shown per second while playing, over the last 30 advances (0 when stopped)."""
        now = time.monotonic() if now is None else now
        times = list(self._advances)
        if len(times) < 2 or now - times[-1] > 1.0:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def stats_line(self, now: float | None = None) -> str:
        """Tracker fps, hypotheses, the solver's iterations and residual and accepted detections of
        the shown frame, playback rate, and why tracking stopped if it did."""
        session = self.session
        recent = session.store.items()[-10:]
        tracker_fps = len(recent) / sum(s.seconds for s in recent) if recent else 0.0
        stored = session.store.get(self.frame_index)
        hypotheses = "-" if stored is None else str(stored.result.diagnostics.n_hypotheses)
        solver = ""
        if stored is not None and stored.result.diagnostics.solver_iterations:
            d = stored.result.diagnostics
            solver = (f"solver {d.solver_iterations} iterations, "
                      f"residual {d.solver_residual_m * 1000:.0f} mm · ")
        accepted = 0 if stored is None else sum(d.status == "accepted" for d in detections_of(stored.result))
        error = "" if session.error is None else f" · ⚠ {session.error}"  # progress is under the slider
        return (
            f"tracker **{tracker_fps:.2f} fps** · {hypotheses} hypotheses/frame · {solver}"
            f"{accepted} accepted detections · playback {self.playback_fps(now):.1f} fps{error}"
        )
