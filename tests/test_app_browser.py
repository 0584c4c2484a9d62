"""The web debugger in real headless Chromium (Playwright): page, scene nodes, controls, picture.

Chromium draws WebGL in software here (SwiftShader) and its main thread is busy rendering, so
buttons are pressed from the keyboard (focus, Enter) rather than with synthetic mouse clicks,
which Playwright cannot deliver reliably to a page that never idles. The screenshot of the
debugger mid-tracking goes to a temporary folder; with TOFMOCAP_README_SCREENSHOT=1 (what
`bash scripts/screenshot.sh` sets) it replaces the README's, static/debugger.png.
"""

from __future__ import annotations

import io
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import viser
from helpers import RECORDINGS, REPO, wait_until
from PIL import Image

from app import colours
from app.bench import CHROMIUM, CHROMIUM_ARGS, FAST, free_port, save_first_frames
from app.debugger import Debugger
from app.scene import detection_radii, detections_of, label_groups
from app.session import Session
from tracker.io.recording import load_recording
from tracker.params import TrackerParams

pytestmark = pytest.mark.browser

WALK = RECORDINGS / "walk.npz"

LAYER_NODES = ("/world/cloud", "/world/body/mesh", "/world/hypotheses", "/world/detections")
README_SCREENSHOT = REPO / "static" / "debugger.png"
MESH_KEY = "\u0000/world/body/mesh"
POLL = 100  # ms: poll on a timer, not on animation frames, which a software-rendered page draws few of
SMALL = {"width": 960, "height": 640}  # pages render in software: small, except for the screenshot


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail(f"Chromium is not installed at {CHROMIUM}: run `bash scripts/setup.sh` to install it")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        context = p.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
            viewport=SMALL,
        )  # fmt: skip
        context.set_default_timeout(60_000)
        yield context
        context.close()


def open_page(browser, url: str):
    page = browser.new_page()
    page.goto(url)
    page.wait_for_function("window.__viserSceneTree !== undefined", polling=POLL)
    return page


def wait_for_nodes(page, names: tuple[str, ...]) -> list[str]:
    page.wait_for_function(
        "names => names.every(n => n in window.__viserSceneTree.getState())", arg=list(names), polling=POLL
    )
    return page.evaluate("Object.keys(window.__viserSceneTree.getState())")


def test_demo_command_serves_the_page(browser, tmp_path: Path) -> None:
    recording = save_first_frames(load_recording(WALK), 3, tmp_path / "walk3.npz")
    params = tmp_path / "fast.json"
    params.write_text(json.dumps(FAST))
    port = free_port()
    command = [sys.executable, "-m", "app", str(recording), "--port", str(port), "--params", str(params),
               "--coarse-mesh", "--paused", "--out-dir", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    try:
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                assert proc.poll() is None, "the demo command exited"
                continue
            if line.startswith("serving "):
                url = line.split(" at ")[-1].strip()
        assert url == f"http://127.0.0.1:{port}"
        page = open_page(browser, url)
        wait_for_nodes(page, LAYER_NODES)
        page.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """An in-process debugger on the bundled walk, paused on frame 0, tracking in the background
    all along the tests (so the screenshot shows it mid-tracking)."""
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    # One render process: the other core stays with the browser, which draws the page in software.
    session = Session(load_recording(WALK), TrackerParams.from_dict({**FAST, "render_processes": 1}))
    debugger = Debugger(server, session, static_dir=tmp_path_factory.mktemp("static"), fine_mesh=False,
                        autoplay=False)  # fmt: skip
    assert session.wait_for(2, 240), session.error
    yield debugger, f"http://127.0.0.1:{server.get_port()}"
    debugger.close()
    server.stop()


@pytest.fixture(scope="module")
def page(browser, live):
    page = open_page(browser, live[1])
    yield page
    page.close()


def press(page, button: str) -> None:
    """Press a GUI button the way a keyboard user does."""
    target = page.get_by_role("button", name=button, exact=True)
    target.focus()
    page.keyboard.press("Enter")


def open_folder(page, title: str) -> None:
    page.get_by_text(title, exact=True).dispatch_event("click")


def bone_poses(page) -> list:
    return page.evaluate(f"window.__viserMutable.skinnedMeshState[{json.dumps(MESH_KEY)}]?.poses ?? null")


def test_scene_tree_holds_the_layers(page) -> None:
    names = wait_for_nodes(page, LAYER_NODES)
    assert {"/world/skeleton/joints", "/world/truth/joints", "/world/camera", "/world/floor"} <= set(names)


def test_tabs_share_the_session_and_closing_one_changes_nothing(browser, page, live) -> None:
    debugger, url = live
    debugger.seek(2)
    other = open_page(browser, url)
    other.get_by_text("frame 2", exact=True).wait_for()
    other.close()
    page.bring_to_front()  # viser applies updates on animation frames, which hidden tabs do not draw
    page.get_by_text("frame 2", exact=True).wait_for()
    debugger.seek(0)
    page.get_by_text("frame 0", exact=True).wait_for()  # the first tab is still served
    assert debugger.session.error is None and not debugger.session.finished


def test_step_advances_the_frame_and_moves_the_bones(page, live) -> None:
    debugger, _ = live
    page.get_by_text("frame 0", exact=True).wait_for()
    page.wait_for_function(
        f"window.__viserMutable.skinnedMeshState[{json.dumps(MESH_KEY)}] !== undefined", polling=POLL
    )
    before = bone_poses(page)
    press(page, "Step")
    page.get_by_text("frame 1", exact=True).wait_for()
    assert debugger.frame_index == 1
    page.wait_for_function(
        "([key, before]) => JSON.stringify(window.__viserMutable.skinnedMeshState[key].poses) !== before",
        arg=[MESH_KEY, json.dumps(before)], polling=POLL,
    )
    after = bone_poses(page)
    moved = [np.abs(np.subtract(a["wxyz"], b["wxyz"])).max() for a, b in zip(after, before, strict=True)]
    assert len(after) == 18 and max(moved) > 1e-3


def test_parameter_slider_changes_the_tracker(page, live) -> None:
    debugger, _ = live
    open_folder(page, "Parameters")
    open_folder(page, "search")
    slider_id = page.locator("label", has_text="max_passes").first.get_attribute("for")
    thumb = page.locator(f"[id='{slider_id}'] [role=slider]")
    assert thumb.get_attribute("aria-valuenow") == "1"
    thumb.focus()
    page.keyboard.press("ArrowRight")
    assert wait_until(lambda: debugger.session.params.search.max_passes == 2, 30)
    tracker = debugger.session.tracker_params
    assert wait_until(lambda: tracker() is not None and tracker().search.max_passes == 2, 120)


def test_screenshot_shows_the_body(page, live, tmp_path: Path) -> None:
    debugger, _ = live
    for close in page.locator(".mantine-Notification-closeButton").all():
        close.dispatch_event("click")  # the "software WebGL" warning would cover the scene
    if page.get_by_text("max_passes", exact=True).count():
        open_folder(page, "Parameters")  # folded again, so the picture shows playback and layers
    debugger.opacity_slider.value = 0.7  # the skeleton and the hypotheses show through the body
    open_folder(page, "Colour legends")  # the picture explains its colours
    page.get_by_text("hypothesis score (hypotheses)", exact=True).wait_for()
    page.set_viewport_size({"width": 1400, "height": 900})
    page.wait_for_function(
        "key => window.__viserSceneTree.getState()[key]?.visibility !== false", arg="/world/body/mesh",
        polling=POLL,
    )
    time.sleep(2.0)  # a few frames of software rendering
    readme = os.environ.get("TOFMOCAP_README_SCREENSHOT") == "1"  # only when asked: a tracked file
    screenshot = README_SCREENSHOT if readme else tmp_path / "debugger.png"
    page.screenshot(path=str(screenshot))
    with_body = np.asarray(Image.open(screenshot).convert("RGB"), np.int16)
    debugger.layer_boxes["body mesh"].value = False
    try:
        page.wait_for_function(
            "key => window.__viserSceneTree.getState()[key]?.visibility === false", arg="/world/body/mesh",
            polling=POLL,
        )
        time.sleep(2.0)
        without = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), np.int16)
    finally:
        debugger.layer_boxes["body mesh"].value = True
        open_folder(page, "Colour legends")
    assert with_body.std() > 20  # not blank
    # The 3-D view between the side panel (its images end near its right edge) and the controls;
    # the panels themselves change as tracking goes on.
    images = page.locator("img").first.bounding_box()
    controls = page.get_by_text("Connected", exact=True).bounding_box()
    left, right = int(images["x"] + images["width"] + 20), int(controls["x"] - 20)
    body = np.abs(with_body - without).max(axis=2)[:, left:right] > 40
    assert body.mean() > 0.005, "the body mesh changes less than 0.5% of the 3-D view"
    rows, _ = np.nonzero(body)
    assert rows.max() - rows.min() > 100  # a person's height, not a speck


def type_into(page, label: str, text: str):
    """Type into the number box of the control labelled `label` (a slider's box or a number
    box), key by key as a person does; returns the box."""
    target = page.locator("label", has_text=label).first.get_attribute("for")
    box = page.locator(f"[id='{target}']")
    if box.evaluate("e => e.tagName") != "INPUT":  # a slider: its box sits beside it
        box = box.locator("xpath=..").locator("input.mantine-NumberInput-input")
    box.focus()
    box.press("Control+a")
    box.type(text, delay=30)
    return box


def show_folder(page, title: str, inside: str) -> None:
    """Open a folder unless what it holds is in view already (a click would fold it)."""
    if not page.get_by_text(inside, exact=True).first.is_visible():
        open_folder(page, title)


def test_typed_values_are_judged_once_complete(page, live) -> None:
    debugger, _ = live
    session, gui = debugger.session, debugger.params_gui
    before = session.params
    try:
        show_folder(page, "Parameters", "Reset to defaults")
        show_folder(page, "search", "max_hypotheses")
        show_folder(page, "preprocess", "max_range_m")
        # "3" of "3000" would be below the slider's 100: only the finished number is judged.
        type_into(page, "max_hypotheses", "3000")
        assert wait_until(lambda: session.params.search.max_hypotheses == 3000, 30)
        assert "refused" not in gui.message.content
        # A number box takes the decimals typed (its step is not the default's whole metres).
        type_into(page, "max_range_m", "4.5")
        assert wait_until(lambda: session.params.preprocess.max_range_m == 4.5, 30)
        # A refused value stays where it was typed, its control marked with the reason.
        box = type_into(page, "min_range_m", "6")
        page.get_by_text("⚠ min_range_m", exact=False).first.wait_for()
        assert box.input_value() == "6"
        assert session.params.preprocess.min_range_m == before.preprocess.min_range_m
        assert "min_range_m < max_range_m" in gui.controls["preprocess.min_range_m"].hint
    finally:
        gui.load(before, "the test's start")


# What each layer holds in the page, read in one go (one JS task: never halfway through a message
# batch, which the page applies within one task): the frame line's and the images' frame, the
# first point of the cloud's first colour level, the first joint, the first hypothesis bone, the
# root bone of the mesh and the first detection label.
LAYER_SAMPLER = """() => {
  window.__layerSamples = [];
  const frameOf = (re) => {
    const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
    for (let n = walker.nextNode(); n; n = walker.nextNode()) {
      const m = n.textContent.match(re); if (m) return Number(m[1]);
    }
    return null;
  };
  const first = (s, name, field) => {
    const x = s[name]?.message?.props?.[field]; return x && x.length ? Array.from(x.slice(0, 3)) : null;
  };
  const cloud = (s) => {  // the first point of the first colour level shown
    for (let k = 0; `/world/cloud/${k}` in s; k++) {
      const node = s[`/world/cloud/${k}`], points = node.message.props.points;
      if (node.visibility !== false && points.length) return [k, ...Array.from(points.slice(0, 3))];
    }
    return null;
  };
  window.__layerSampler = setInterval(() => {
    const s = window.__viserSceneTree.getState();
    const mesh = window.__viserMutable.skinnedMeshState["\\u0000/world/body/mesh"];
    const label = s["/world/detections/labels/0"];
    window.__layerSamples.push({
      line: frameOf(/^frame (\\d+)$/), images: frameOf(/^frame (\\d+): measured/),
      cloud: cloud(s),
      skeleton: first(s, "/world/skeleton/joints", "batched_positions"),
      hypotheses: first(s, "/world/hypotheses", "batched_positions"),
      mesh: mesh ? Array.from(mesh.poses[0].position) : null,
      label: label && label.visibility !== false ? label.position ?? null : null,
    });
  }, 25);
}"""


def layer_fingerprints(debugger, index: int) -> dict[str, np.ndarray]:
    """What each layer of frame `index` starts with, as the page should hold it."""
    frame, stored = debugger.recording.frame(index), debugger.session.store.get(index)
    result = stored.result
    hyp = result.diagnostics.hypotheses
    dets = detections_of(result)
    valid = frame.depth > 0
    level = colours.levels(frame.depth[valid], 0.5, 5.0)  # the cloud's colour levels (depth colours)
    out = {
        "cloud": np.r_[level.min(), frame.intrinsics.backproject(frame.depth)[valid][np.argmin(level)]],
        "skeleton": stored.joints[np.isfinite(stored.joints).all(axis=1)][0],
        "hypotheses": (hyp.joints[0, 0] + hyp.joints[0, 1]) / 2,
        "mesh": result.estimate.part_transforms[0][:3, 3],
    }
    if dets:
        out["label"] = label_groups(dets, detection_radii(dets))[0].position
    return out


def test_a_seek_shows_every_layer_of_one_frame(page, live) -> None:
    debugger, _ = live
    assert wait_until(lambda: len(debugger.session.store) >= 3, 120), debugger.session.error
    frames = [s.result.estimate.index for s in debugger.session.store.items()][:3]
    expected = {i: layer_fingerprints(debugger, i) for i in frames}

    def frames_of(layer: str, value) -> set[int] | None:
        """The frames whose `layer` starts with `value` (two frames may share a bone's place)."""
        if value is None:
            return None
        return {i for i in frames if layer in expected[i]
                and np.abs(np.subtract(value, expected[i][layer])).max() < 1e-4}  # fmt: skip

    page.evaluate(LAYER_SAMPLER)
    try:
        # Seeks faster than a software-rendered page draws, so that frames pile up and coalesce.
        for i in [frames[1], frames[0], frames[2], frames[1], frames[2], frames[0], frames[1]]:
            debugger.seek(i)
            time.sleep(0.15)
        page.get_by_text(f"frame {frames[1]}", exact=True).wait_for()
        time.sleep(0.5)
        samples = page.evaluate("window.__layerSamples")
    finally:
        page.evaluate("clearInterval(window.__layerSampler)")
    shown = []
    for sample in samples:
        line = sample["line"]
        if line is None:
            continue
        named = {"images": {sample["images"]}}
        for layer in ("cloud", "skeleton", "hypotheses", "mesh", "label"):
            named[layer] = frames_of(layer, sample[layer])
        assert all(line in held for held in named.values() if held is not None), f"frame {line}: {named}"
        shown.append({"line": line} | named)
    assert shown and shown[-1]["line"] == frames[1] and None not in (shown[-1]["cloud"], shown[-1]["mesh"])
    assert shown[-1]["cloud"] == {frames[1]}  # the cloud's first point (sensor noise) tells frames apart
    assert len({s["line"] for s in shown}) >= 2  # the samples saw the page change frames


def test_keyboard_shortcuts_play_step_and_jump(page, live) -> None:
    debugger, _ = live
    page.evaluate("document.activeElement?.blur()")  # keys typed into a control are the control's
    page.get_by_text("space", exact=True).first.wait_for()  # the help line lists the keys
    debugger.seek(1)
    assert wait_until(lambda: debugger.frame_index == 1)
    page.keyboard.press("ArrowRight")
    assert wait_until(lambda: debugger.frame_index == 2, 30)
    page.keyboard.press("ArrowLeft")
    assert wait_until(lambda: debugger.frame_index == 1, 30)
    page.keyboard.press("End")
    assert wait_until(lambda: debugger.frame_index == len(debugger.recording) - 1, 30)
    page.keyboard.press("Home")
    assert wait_until(lambda: debugger.frame_index == 0, 30)
    page.keyboard.press("Space")
    assert wait_until(lambda: debugger.playing, 30)
    page.keyboard.press("Space")
    assert wait_until(lambda: not debugger.playing, 30)
