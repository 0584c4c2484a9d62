"""The debugger's server under strain: tabs coming and going, a tab that stops reading,
parameters at their extremes while playing, recordings switched mid-track, a short soak.

Clients are real websocket connections (app.wsclient) to a loopback viser server; a longer soak
is `python -m app.soak`, and the slow test here runs every parameter extreme through the tracker.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
from helpers import copied_session, first_frames, wait_until

from app.__main__ import parse_args
from app.bench import FAST
from app.debugger import Debugger
from app.gui import value_at
from app.session import Session
from app.soak import buffered_messages, soak
from app.soak import main as soak_main
from app.wsclient import ViewerClient
from tracker.io.recording import Recording
from tracker.params import TrackerParams
from tracker.tracker import Tracker

N_FRAMES = 4


@pytest.fixture(scope="module")
def short_recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Recording]:
    folder = tmp_path_factory.mktemp("server")
    return {name: first_frames(name, N_FRAMES, folder) for name in ("walk", "jumps")}


@pytest.fixture(scope="module")
def tracked(short_recordings: dict[str, Recording]) -> Session:
    session = Session(short_recordings["walk"], TrackerParams.from_dict(FAST))
    assert session.wait_for(N_FRAMES, 300), session.error
    yield session
    session.close()


def frames_advance(debugger: Debugger, changes: int, timeout: float = 120.0) -> bool:
    """Whether the shown frame changes `changes` times: playback goes on, however slowly a loaded
    machine plays (the timeout only stops a test whose playback stopped)."""
    seen, last = 0, debugger.frame_index
    deadline = time.monotonic() + timeout
    while seen < changes:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
        if debugger.frame_index != last:
            seen, last = seen + 1, debugger.frame_index
    return True


def worker_threads() -> int:
    return sum(t.name == "tracker-worker" and t.is_alive() for t in threading.enumerate())


def test_the_server_listens_on_loopback_unless_told_otherwise() -> None:
    assert parse_args([]).host == "127.0.0.1"
    assert parse_args(["--host", "0.0.0.0"]).host == "0.0.0.0"


def test_ten_tabs_come_and_go_while_playing(server, tracked: Session, tmp_path: Path) -> None:
    # At 5 frames/s: the server encodes every frame once per tab, and ten tabs at full rate are
    # a load test, not this one.
    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=True, static_dir=tmp_path,
                        fps=5.0)
    internals = server._websock_server
    try:
        assert wait_until(lambda: debugger._drawn is not None)
        threads_before = threading.active_count()
        for _ in range(3):
            clients = [ViewerClient(server.get_port()) for _ in range(10)]
            for client in clients:
                client.send_camera()
            for client in clients:  # each is sent the whole scene
                assert client.read_until("ReplayDoneMessage", 20)
                assert {"PointCloudMessage", "SkinnedMeshMessage"} <= client.types
            assert wait_until(lambda: len(server.get_clients()) == 10, 10)
            assert frames_advance(debugger, 2)  # playback goes on meanwhile
            for client in clients:
                client.close()
            assert wait_until(lambda: len(server.get_clients()) == 0, 10)
        # Nothing of the 30 connections is left: no client state, no read cursors, no threads.
        assert wait_until(lambda: not internals._client_state_from_id, 10)
        assert not internals.get_message_buffer().generator_cursors
        assert threading.active_count() <= threads_before + 1
    finally:
        debugger.close()


def test_a_tab_that_stops_reading_does_not_hold_up_playback(server, tracked: Session, tmp_path: Path) -> None:
    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=True, static_dir=tmp_path)
    stalled = ViewerClient(server.get_port(), max_queue=16)  # stops reading once 16 payloads wait
    try:
        stalled.send_camera()
        assert wait_until(lambda: len(server.get_clients()) == 1, 10)
        assert frames_advance(debugger, 20)  # with the stalled tab connected all along
        assert stalled.read(5.0) > 0  # the stalled tab still gets its messages when it reads again
    finally:
        stalled.close()
        debugger.close()


def extremes(handle: Any) -> list[Any]:
    """The values at the ends of a control's range (both states of a checkbox, every choice)."""
    if isinstance(handle, viser.GuiSliderHandle):
        return [handle.min, handle.max]
    if isinstance(handle, viser.GuiCheckboxHandle):
        return [not handle.value, handle.value]
    if isinstance(handle, viser.GuiDropdownHandle):
        return list(handle.options)
    if isinstance(handle, viser.GuiVector3Handle):
        return [(0.0, 0.0, 0.0), (1e9, -1e9, 1e9)]
    if isinstance(handle, viser.GuiNumberHandle):
        return [handle.min if handle.min is not None else -1e9, 1e9]
    return []


CHEAPEST = {"init": {"fit_body": False, "limb_restarts": 0}, "detect": False, "render_batch": 1,
            "render_processes": 1,  # no helper processes to start for each new session
            "search": {"max_passes": 1, "max_hypotheses": 100, "coarse_points": 2, "fine_points": 0,
                       "keep_best": 1, "limb_poses": False, "recover_px": 0},
            "likelihood": {"downsample": 4, "window": 3, "truncation_m": 0.02}}  # fmt: skip


def test_parameters_at_their_extremes_while_playing(server, tracked: Session, tmp_path: Path) -> None:
    session = copied_session(tracked, start=True)  # a live worker, idle until asked to re-track
    debugger = Debugger(server, session, fine_mesh=False, autoplay=True, static_dir=tmp_path)
    gui = debugger.params_gui
    try:
        tried = refused = 0
        for path, handle in gui.controls.items():
            for value in extremes(handle):
                handle.value = value
                tried += 1
                held = value_at(session.params, path)
                assert handle.value == held, path  # the control shows what the tracker will use
                if held != value:
                    refused += 1
                    assert "refused" in gui.message.content and path in gui.message.content
        assert tried > 80 and 0 < refused < tried
        assert frames_advance(debugger, 5) and session.error is None
        # The numbers that size an allocation are refused at the top: the typed-in 1e9 would have
        # taken every byte of memory.
        assert session.params.preprocess.floor_ransac_iterations <= 4096
        # Re-track the last frames with the cheapest corner of the tree: tracked, nothing breaks.
        gui.load(TrackerParams.from_dict(CHEAPEST), "test")
        debugger.seek(N_FRAMES - 2)
        debugger.retrack_here()
        assert session.wait_for(N_FRAMES, 120) and session.error is None
        assert session.store.get(N_FRAMES - 1).params == TrackerParams.from_dict(CHEAPEST)
    finally:
        debugger.close()


def test_switching_recordings_while_tracking(server, short_recordings: dict[str, Recording], tmp_path: Path,
                                             capfd: pytest.CaptureFixture) -> None:  # fmt: skip
    walk, jumps = short_recordings["walk"], short_recordings["jumps"]
    workers_before = worker_threads()  # other tests' idle sessions may hold workers
    # The cheapest settings: an automatic start takes about a second, so the replaced sessions'
    # workers, each finishing the frame it is on, are soon done.
    debugger = Debugger(server, Session(walk, TrackerParams.from_dict(CHEAPEST)), fine_mesh=False,
                        autoplay=True, static_dir=tmp_path)  # fmt: skip
    try:
        nodes = None
        for i in range(4):
            assert wait_until(lambda: debugger.session.busy_index is not None, 60)  # mid-frame
            debugger.open_recording(jumps if i % 2 == 0 else walk)
            drawn = lambda: debugger._drawn is not None and debugger._drawn[0] == id(debugger.session)  # noqa: E731
            assert wait_until(drawn, 30)
            counts = (len(server.scene._handle_from_node_name), len(server.gui._gui_input_handle_from_uuid),
                      len(server.gui._container_handle_from_uuid))
            if nodes is None:
                nodes = counts
            assert counts == nodes  # each switch replaces the layers and panels: nothing piles up
        assert debugger.recording is walk and debugger.frame_slider.max == N_FRAMES - 1
        assert debugger.session.wait_for(N_FRAMES, 300), debugger.session.error
        assert wait_until(lambda: worker_threads() == workers_before + 1, 120)  # replaced ones ended
        assert [s.result.estimate.index for s in debugger.session.store.items()] == list(range(N_FRAMES))
    finally:
        debugger.close()
    assert "Traceback" not in capfd.readouterr().err


def test_a_short_soak_keeps_memory_and_the_message_buffer_flat(server, tracked: Session,
                                                               tmp_path: Path) -> None:  # fmt: skip
    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=False, static_dir=tmp_path)
    reader = ViewerClient(server.get_port())
    try:
        reader.send_camera()
        numbers = soak(debugger, frames=600, clients=[reader], warmup=150, checkpoints=3)
    finally:
        reader.close()
        debugger.close()
    # The reader was fed during playback: at least a frame's worth of updates (point cloud, mesh,
    # panels) after the warm-up. Viser drops superseded updates, so how many depends on load.
    assert reader.closed is None
    assert numbers["frames"] == 600 and numbers["client_messages_after_warmup"][0] >= 5
    counts = [s["buffered_messages"] for s in numbers["samples"]]
    assert max(counts) == min(counts)  # what a new tab would be sent does not grow with playback
    assert numbers["rss_growth_mb"] < 20
    assert buffered_messages(server) == counts[-1]
    # The only error a draw may meet is viser's own wake-up race (see app.soak), never ours.
    assert set(numbers["draw_errors"]) <= {"deque mutated during iteration"}


def test_the_soak_command_refuses_a_run_shorter_than_its_warmup(capsys: pytest.CaptureFixture) -> None:
    assert soak_main(["--frames", "10", "--warmup", "50"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--frames (10) must exceed --warmup (50)" in err[0]


@pytest.mark.slow
def test_every_parameter_extreme_tracks_without_an_error(server, tracked: Session, tmp_path: Path) -> None:
    """Each control's extreme values the tree accepts, one at a time on top of the cheapest
    settings, through a real tracker step on two frames."""
    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=False, static_dir=tmp_path)
    controls = debugger.params_gui.controls
    cases = [(path, value) for path, handle in controls.items() for value in extremes(handle)]
    debugger.close()
    base = TrackerParams.from_dict(CHEAPEST)
    frames = [tracked.recording.frame(i) for i in range(2)]
    for path, value in cases:
        try:
            params = base.replace_path(path, list(value) if isinstance(value, tuple) else value)
        except (ValueError, KeyError, TypeError):
            continue  # refused by the tree, as the controls refuse it
        tracker = Tracker(params)
        try:
            results = [tracker.step(frame) for frame in frames]
        finally:
            tracker.close()
        assert all(np.isfinite(r.estimate.joints).all() or r.estimate.status == "no_subject"
                   for r in results), (path, value)
