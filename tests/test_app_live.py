"""The debugger on a live source: a recording replayed as a camera; the frames the tracker is too
slow for are dropped and counted, the latency is shown, and a recording made from the source opens
in the recorded debugger to step through. The same in headless Chromium is marked slow: a page
drawing a live scene in software on two loaded cores takes tens of seconds to answer a key press."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest
import viser
from helpers import RECORDINGS, wait_until
from test_app_browser import browser, open_page, press  # noqa: F401 (browser is a fixture)

from app.__main__ import main
from app.bench import free_port, save_first_frames
from app.live import LiveDebugger, open_live
from tracker.io.recording import load_recording
from tracker.params import TrackerParams

# The ICP solver with a quick automatic start (no body fit, no limb restarts), one GL process.
ICP = {"search": {"method": "icp"}, "init": {"fit_body": False, "limb_restarts": 0}, "render_processes": 1}
FRAMES = 40  # of the bundled walk, replayed in a loop at 100 frames/s: faster than any tracker here


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("replayed")
    return save_first_frames(load_recording(RECORDINGS / "walk.npz"), FRAMES, folder / "walk40.npz")


def live_view(walk: Path, folder: Path) -> tuple[LiveDebugger, viser.ViserServer]:
    """A live view of the replayed walk, saving its recordings into `folder`."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    debugger = LiveDebugger(server, open_live("replay", walk, fps=100.0), TrackerParams.from_dict(ICP),
                            recordings_dir=folder, static_dir=folder, fine_mesh=False,
                            max_fps=2.0)  # fmt: skip (a page drawing in software, on a loaded machine)
    return debugger, server


def check_capture(path: Path, walk: Path) -> int:
    """Assert that the recording at `path` holds consecutive frames of the replayed loop, every one
    the camera delivered while recording (the dropped ones too); returns how many."""
    saved, source = load_recording(path), load_recording(walk)
    n = len(saved)
    assert n >= 12 and saved.intrinsics == source.intrinsics and saved.meta["fps"] == 100.0
    period = source.duration / (FRAMES - 1)
    came = np.rint((saved.timestamps - source.timestamps[0]) / period).astype(int)
    assert np.array_equal(np.diff(came), np.ones(n - 1, int))
    np.testing.assert_array_equal(saved.depth, source.depth[came % FRAMES])
    return n


def test_a_live_view_drops_frames_measures_latency_and_records(walk: Path, tmp_path: Path) -> None:
    debugger, server = live_view(walk, tmp_path)
    try:
        tracker, source = debugger.tracker, debugger.live.source
        assert wait_until(lambda: tracker.tracked >= 3 and len(debugger.latencies) >= 2, 120), tracker.error
        indices = [s.result.estimate.index for s in tracker.store.items()]
        assert np.diff(indices).max() > 1 and source.dropped > 0  # the newest frame, not the next
        lat = debugger.latency()
        assert lat.tracking > 0 and lat.total >= max(lat.waiting, lat.tracking, lat.drawing)
        shown = r"latency \*\*\d+ ms\*\* .* dropped \*\*[1-9]\d*\*\* of \d+ frames"
        assert re.search(shown, debugger.stats_line())
        debugger.start_recording()
        assert wait_until(lambda: len(debugger.capture) >= 12, 30)
        path = debugger.stop_recording()
        assert wait_until(lambda: debugger.saved == [path], 30), debugger.capture_text.content
        n = check_capture(path, walk)
        assert path.name in debugger.recording_dropdown.options
        playback = debugger.open_recording(load_recording(path))
        assert playback.recording.path == path and len(playback.recording) == n
        assert wait_until(lambda: not debugger.live.source.reading, 30)  # the live source is closed
        assert playback.session.wait_for(1, 60), playback.session.error
    finally:
        debugger.close()
        server.stop()


@pytest.fixture(scope="module")
def live(walk: Path, tmp_path_factory):
    debugger, server = live_view(walk, tmp_path_factory.mktemp("recordings"))
    yield debugger, f"http://127.0.0.1:{server.get_port()}"
    debugger.close()
    server.stop()


@pytest.fixture(scope="module")
def page(browser, live):  # noqa: F811
    page = open_page(browser, live[1])
    yield page
    page.close()


def page_text(page) -> str:
    return page.evaluate("document.body.innerText")


@pytest.mark.slow
@pytest.mark.browser
def test_the_live_view_drops_what_the_tracker_cannot_take_and_shows_the_latency(page, live) -> None:
    debugger, _ = live
    tracker = debugger.tracker
    shown = (r"live frame \d+[\s\S]*latency (\d+) ms \(waiting (\d+) · tracking (\d+) · drawing (\d+)"
             r"[\s\S]*dropped (\d+) of (\d+) frames")
    page.wait_for_function("re => new RegExp(re).test(document.body.innerText)", arg=shown, polling=200)
    latency, waiting, tracking, drawing, dropped, read = map(int, re.search(shown, page_text(page)).groups())
    # The automatic start alone takes tens of frame periods: those frames were dropped.
    assert 0 < dropped < read <= debugger.live.source.frames_read
    assert dropped <= debugger.live.source.dropped + debugger.tracker.skipped
    assert tracking > 0 and latency >= max(waiting, tracking, drawing) and latency < 60_000
    assert wait_until(lambda: tracker.tracked >= 2, 60), tracker.error
    indices = [s.result.estimate.index for s in tracker.store.items()]
    assert np.diff(indices).max() > 1  # the tracker took the newest frame, not the next one


@pytest.mark.slow
@pytest.mark.browser
def test_a_recording_of_the_live_source_opens_to_step_through(page, live, walk: Path) -> None:
    debugger, _ = live
    debugger.track_box.value = False  # the recording needs no tracking, the CPU goes to the page
    assert wait_until(lambda: "paused" in debugger.stats_line() and debugger.tracker.busy_index is None, 30)
    press(page, "Start recording")
    assert wait_until(lambda: debugger.capture is not None and len(debugger.capture) >= 12, 30)
    press(page, "Stop recording")
    page.get_by_text(re.compile(r"saved live-\d{8}-\d{6}\.npz: \d+ frames")).wait_for()
    n = check_capture(debugger.saved[0], walk)

    debugger.recording_dropdown.value = debugger.saved[0].name  # what choosing it on the page does
    page.get_by_text("frame 0", exact=True).wait_for()
    assert f"frame 0 of {n}" in page_text(page) and "Start recording" not in page_text(page)
    press(page, "Step")
    page.get_by_text("frame 1", exact=True).wait_for()
    playback = debugger.playback
    assert playback.frame_index == 1 and playback.recording.path == debugger.saved[0]
    assert playback.session.error is None


def test_a_realsense_camera_without_its_package_is_one_line(monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # an import of it now fails
    assert main(["--live", "realsense"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'tofmocap[realsense]'" in err
