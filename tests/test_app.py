"""The web debugger without a browser: parameter controls, the tracking session, layers, exports."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import viser
from helpers import copied_session, first_frames, wait_until

from app import colours
from app.__main__ import debugger_params, main
from app.bench import FAST
from app.debugger import Debugger
from app.delivery import window_messages
from app.export import joints_csv, track_result, write_tracks
from app.gui import ParamControls, walk
from app.legends import legend_html
from app.panels import frame_images
from app.scene import LAYERS, DrawOptions, MeshCache, SceneLayers, detections_of
from app.session import ResultStore, Session
from app.timeline import STATUS_COLOURS, UNTRACKED, binned, duration, progress, runs, strip_html
from tracker.__main__ import main as tracker_main
from tracker.evidence.association import DetectionOutcome
from tracker.io.recording import load_recording, save_recording
from tracker.io.results import load_result
from tracker.model.body import BodyModel
from tracker.observe.detect import Detection
from tracker.params import TrackerParams
from tracker.smoothing import smooth_joints

N_FRAMES = 6  # the first frames of the bundled walk recording (with ground truth)


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> Session:
    walk = first_frames("walk", N_FRAMES, tmp_path_factory.mktemp("app"))
    session = Session(walk, TrackerParams.from_dict(FAST))
    assert session.wait_for(N_FRAMES, 300), session.error
    yield session
    session.close()


# --- parameter controls -----------------------------------------------------------------


class Holder:
    """Stands in for the session: holds the parameters the controls read and apply."""

    def __init__(self) -> None:
        self.params = TrackerParams()
        self.applied: list[TrackerParams] = []

    def apply(self, params: TrackerParams) -> None:
        self.params = params
        self.applied.append(params)


def make_controls(server: viser.ViserServer, tmp_path: Path) -> tuple[ParamControls, Holder]:
    holder = Holder()
    return ParamControls(server, lambda: holder.params, holder.apply, tmp_path), holder


def test_controls_follow_the_parameter_tree(server, tmp_path: Path) -> None:
    controls, _ = make_controls(server, tmp_path)
    leaves = [leaf.path for _, group in walk(TrackerParams) for leaf in group]
    assert sorted(controls.controls) == sorted(leaves)
    c = controls.controls
    assert isinstance(c["search.max_passes"], viser.GuiSliderHandle)
    assert (c["search.max_passes"].min, c["search.max_passes"].max, c["search.max_passes"].step) == (1, 10, 1)
    assert c["likelihood.truncation_m"].label == "truncation_m (m)"
    assert "largest error one pixel can contribute" in c["likelihood.truncation_m"].hint
    assert isinstance(c["search.limb_poses"], viser.GuiCheckboxHandle)
    assert c["renderer"].options == ("gl", "ref")
    assert isinstance(c["preprocess.ransac_sample"], viser.GuiNumberHandle)  # no metadata: a number box
    assert c["preprocess.floor_up"].value == (0.0, -1.0, 0.0)
    for path, handle in c.items():  # every default is exactly representable by its control
        if isinstance(handle, viser.GuiSliderHandle):
            assert handle.min <= handle.value <= handle.max, path


def test_a_change_is_applied_to_the_parameters(server, tmp_path: Path) -> None:
    controls, holder = make_controls(server, tmp_path)
    controls.controls["search.max_passes"].value = 2
    controls.controls["likelihood.truncation_m"].value = 0.2
    assert holder.params.search.max_passes == 2 and holder.params.likelihood.truncation_m == 0.2
    assert controls.message.content == ""


def test_bad_values_are_refused_with_a_message(server, tmp_path: Path) -> None:
    controls, holder = make_controls(server, tmp_path)
    c = controls.controls
    c["preprocess.min_range_m"].value = 6.0  # above max_range_m
    assert holder.params == TrackerParams() and holder.applied == []
    assert c["preprocess.min_range_m"].value == 0.3  # put back
    assert "preprocess.min_range_m" in controls.message.content and "refused" in controls.message.content
    assert "min_range_m < max_range_m" in controls.message.content
    c["search.max_passes"].value = 50
    assert c["search.max_passes"].value == 3 and "outside [1, 10]" in controls.message.content
    c["search.max_passes"].value = 4  # a good value clears the message
    assert holder.params.search.max_passes == 4 and controls.message.content == ""


def test_parameters_load_from_json_and_reset(server, tmp_path: Path) -> None:
    controls, holder = make_controls(server, tmp_path)
    assert controls.load_json(b'{"search": {"max_passes": 4}, "renderer": "ref"}', "p.json", None)
    assert holder.params.search.max_passes == 4 and controls.controls["search.max_passes"].value == 4
    assert controls.controls["renderer"].value == "ref"
    assert not controls.load_json(b'{"search": {"max_pases": 4}}', "typo.json", None)
    assert "unknown parameter search.'max_pases'" in controls.message.content
    assert not controls.load_json(b"{", "broken.json", None)
    assert "not valid JSON" in controls.message.content
    assert holder.params.search.max_passes == 4
    controls.load(TrackerParams(), "defaults")
    assert holder.params == TrackerParams() and controls.controls["search.max_passes"].value == 3


# --- session ----------------------------------------------------------------------------


def test_session_tracks_every_frame_in_the_background(tracked: Session) -> None:
    items = tracked.store.items()
    assert [s.result.estimate.index for s in items] == list(range(N_FRAMES))
    assert items[0].result.estimate.status == "started"
    assert all(s.result.estimate.status == "tracking" for s in items[1:])
    gt = tracked.recording.frame(3).gt_joints
    assert np.nanmean(np.linalg.norm(items[3].result.estimate.joints - gt, axis=1)) < 0.25
    assert all(np.array_equal(s.joints, s.result.estimate.joints) for s in items)  # smoothing 0: raw


def test_the_debugger_tracks_with_the_solver_and_shows_its_iterations(server, tmp_path: Path) -> None:
    walk = first_frames("walk", 4, tmp_path)
    session = Session(walk, TrackerParams.from_dict({"search": {"method": "icp"}}))
    debugger = Debugger(server, session, static_dir=tmp_path, fine_mesh=False, autoplay=False)
    try:
        assert session.wait_for(4, 120), session.error
        items = session.store.items()
        solved = [s.result.diagnostics for s in items[1:]]
        assert all(d.solver_iterations > 0 and 0.0 < d.solver_residual_m < 0.05 for d in solved)
        assert all(d.n_hypotheses < 40 for d in solved)  # a few rendered candidates, not thousands
        debugger.step(2)
        assert wait_until(lambda: debugger._drawn is not None and debugger._drawn[1] == 2)
        assert "solver" in debugger.stats_line() and "iterations" in debugger.stats_line()
        debugger.panels.update_plots(session.store, None, 2)
        frames, iterations, residual, cursor = debugger.panels.solver_plot.data
        assert np.all(iterations > 0) and np.all(residual < 50.0)
        # The shown frame is marked by a vertical line: frame 2 repeated, the curves unchanged there.
        assert list(frames) == [0, 1, 2, 2, 2, 2, 3] and len(set(iterations[2:6])) == 1
        assert cursor.max() == max(iterations.max(), residual.max()) and frames[cursor.argmax()] == 2
        assert set(cursor[frames != 2]) == {cursor.min()}
    finally:
        debugger.close()
        session.close()


def test_retracking_resumes_from_the_stored_frame_with_new_parameters(tracked: Session) -> None:
    session = copied_session(tracked, start=True)
    try:
        before = session.store.items()
        assert session.tracker_params() is None  # everything tracked: no tracker was needed
        new = tracked.params.replace_path("search.max_passes", 2)
        session.set_params(new)
        session.retrack_from(3)
        assert len(session.store) == 3
        assert session.wait_for(N_FRAMES, 120), session.error
        after = session.store.items()
        assert all(a is b for a, b in zip(after[:3], before[:3], strict=True))  # kept as they were
        assert all(s.params.search.max_passes == 2 for s in after[3:]) and session.tracker_params() == new
        assert after[3].result.estimate.status == "tracking"  # resumed from frame 2, not started afresh
        assert np.linalg.norm(after[3].result.estimate.state[:3] - before[2].result.estimate.state[:3]) < 0.2
    finally:
        session.close()


# --- layers, debugger, exports -------------------------------------------------------------


def test_detections_are_drawn_with_what_association_made_of_them(server, tracked: Session) -> None:
    stored = tracked.store.get(2)
    d = stored.result.diagnostics
    real = detections_of(stored.result)  # the tracker's own, judged by association
    assert real and {x.label for x in real} <= {"head", "hand", "foot"}
    assert [x.status for x in real] == [o.status for o in d.outcomes]
    assert {x.status for x in real} <= {"accepted", "rejected", "pruned", "ignored"}
    head = Detection("head", (0.0, -0.6, 3.3), 0.9, (88, 20), (0.0, -1.0), 0.7)
    hand = Detection("hand", (0.3, 0.1, 3.0), 0.7, (120, 70), (1.0, 0.0), 0.6)
    unjudged = replace(stored.result, diagnostics=replace(d, outcomes=[], detections=[head, hand]))
    assert [(x.label, x.status) for x in detections_of(unjudged)] == [("head", "detected"),
                                                                      ("hand", "detected")]  # fmt: skip
    outcomes = [DetectionOutcome(head, "accepted", "head", 0.05),
                DetectionOutcome(hand, "pruned", "l_hand", 0.02)]  # fmt: skip
    judged = replace(stored.result, diagnostics=replace(d, outcomes=outcomes, detections=[head, hand]))
    scene = SceneLayers(server, tracked.recording.intrinsics, MeshCache(fine=False))
    options = DrawOptions(visible={layer: True for layer in LAYERS})
    scene.draw(tracked.recording.frame(2), replace(stored, result=judged), options)
    assert scene.detections.visible and scene.detections.batched_positions.shape == (2, 3)
    assert tuple(scene.detections.batched_colors[0]) == colours.CLASS_COLOURS["head"]
    assert [label.text for label in scene._labels] == ["head 0.90 accepted", "hand 0.70 pruned"]
    # Each label sits on the top of its sphere (camera y points down) and grows away from the other.
    np.testing.assert_allclose(scene._labels[0].position, (0.0, -0.6 - 0.06 - 0.01, 3.3), atol=1e-6)
    assert (scene._labels[0].anchor, scene._labels[1].anchor) == ("bottom-right", "bottom-left")
    feet = [Detection("foot", (0.1, 0.9, 3.0), 0.5, (90, 130), (0.0, 1.0), 0.5),
            Detection("foot", (0.15, 0.88, 3.05), 0.8, (92, 130), (0.0, 1.0), 0.5)]  # fmt: skip
    close = replace(stored.result, diagnostics=replace(d, outcomes=[], detections=feet))
    scene.draw(tracked.recording.frame(2), replace(stored, result=close), options)
    shown = [label for label in scene._labels if label.visible]  # two feet 7 cm apart: one label
    assert [label.text for label in shown] == ["foot 0.80 detected\nfoot 0.50 detected"]
    empty = replace(stored.result, diagnostics=replace(d, outcomes=[], detections=[]))
    scene.draw(tracked.recording.frame(2), replace(stored, result=empty), options)
    assert not scene.detections.visible and not any(label.visible for label in scene._labels)


def test_a_frame_fits_in_one_websocket_message(server, tracked: Session) -> None:
    """viser applies one websocket message at once in the page and puts at most
    `window_messages` in one; a frame with more would reach the page in pieces."""
    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=False)
    buffer = server._websock_server.get_message_buffer()
    try:
        counts = []
        for index in (0, 1, 2, 3):  # the first shows every layer's nodes, the rest only update them
            with debugger._lock:  # nothing else of the playback thread's in between
                first = buffer.message_counter
                debugger.draw_now(index)
                counts.append(buffer.message_counter - first)
        assert min(counts) > 30 and max(counts) < window_messages(server), counts  # 18 bones alone take 36
        assert max(counts[1:]) < 0.8 * window_messages(server), counts
    finally:
        debugger.close()


def test_hypotheses_are_drawn_as_the_tracker_posed_them(server, tracked: Session) -> None:
    stored = tracked.store.get(3)
    hyp = stored.result.diagnostics.hypotheses
    assert len(hyp) > 4 and hyp.joints.shape == (len(hyp), 16, 3)
    assert np.all(np.diff(hyp.scores) <= 0)  # best first
    body = BodyModel(stored.result.estimate.body_shape)
    np.testing.assert_allclose(hyp.joints, body.joints(hyp.states), atol=1e-9)  # the poses the states name
    scene = SceneLayers(server, tracked.recording.intrinsics, MeshCache(fine=False))
    scene.draw(tracked.recording.frame(3), stored, DrawOptions(visible={layer: True for layer in LAYERS},
                                                               n_hypotheses=4))  # fmt: skip
    drawn = scene.hypotheses.batched_positions.reshape(4, 15, 3)  # capsule centres: bone midpoints
    np.testing.assert_allclose(drawn[:, 0], (hyp.joints[:4, 0] + hyp.joints[:4, 1]) / 2, atol=1e-5)


def test_debugger_steps_through_stored_frames(server, tracked: Session, tmp_path: Path) -> None:
    debugger = Debugger(server, copied_session(tracked), static_dir=tmp_path, fine_mesh=False, autoplay=False)
    try:
        assert wait_until(lambda: debugger._drawn is not None and debugger._drawn[1] == 0)
        bones0 = np.array([b.wxyz for b in debugger.scene.mesh.bones])
        debugger.step(1)
        assert wait_until(lambda: debugger._drawn[1] == 1)
        bones1 = np.array([b.wxyz for b in debugger.scene.mesh.bones])
        assert np.abs(bones1 - bones0).max() > 1e-3
        assert debugger.frame_slider.value == 1 and "**frame 1** of 6" in debugger.panels.frame_text.content
        debugger.step(-5)
        assert debugger.frame_index == 0  # clamped at the first frame
        debugger.set_playing(True)
        assert wait_until(lambda: debugger.frame_index == 3, 10)  # playback runs through stored frames
        assert "hypotheses/frame" in debugger.stats_line()
        replay = debugger.export_replay()
        assert replay.parent == tmp_path and "__VISER_EMBED_DATA__" in replay.read_text()

        empty = tmp_path / "empty.npz"  # a wall and nobody: tracked fast, nothing to fit
        save_recording(empty, np.full((3, 144, 176), 3000, np.uint16), tracked.recording.intrinsics,
                       np.arange(3) / 25.0, {"sensor": "test", "fps": 25.0, "source": "test"})  # fmt: skip
        debugger.open_recording(load_recording(empty))
        assert debugger.frame_slider.max == 2 and debugger.recording_dropdown.value == str(empty)
        assert debugger.session.wait_for(3, 60), debugger.session.error
        debugger.seek(1)
        assert wait_until(lambda: debugger._drawn is not None and debugger._drawn[1] == 1)
        assert debugger.session.store.get(1).result.estimate.status == "no_subject"
        assert not debugger.scene.mesh.visible and not debugger.scene.hypotheses.visible
        shown = [c for c in debugger.scene.cloud_levels if c.visible]
        assert debugger.scene.cloud.visible and sum(len(c.points) for c in shown) == 144 * 176
    finally:
        debugger.close()


def test_the_timeline_shows_each_frame_progress_and_stale_results(server, tracked: Session) -> None:
    status = ["started", "tracking", "tracking", "lost", UNTRACKED]
    html = strip_html(status, 3)
    # One colour run per status run, in frame order, and the mark in the middle of frame 3 of 5.
    assert [r[0] for r in runs(status)] == ["started", "tracking", "lost", UNTRACKED]
    assert f"{STATUS_COLOURS['tracking']} 20.000% 60.000%" in html and "left:calc(70.000% - 1px)" in html
    assert "automatic start" in html and "nobody" not in html  # the legend names what is there
    long = ["tracking"] * 5000
    long[1234] = "lost"  # one lost frame of 5,000 still shows, in a strip of 400 stretches
    assert len(binned(long)) == 400 and binned(long).count("lost") == 1 and binned(long)[98] == "lost"
    items = tracked.store.items()
    assert progress(items, 6, None, False)[1] == "all 6 frames tracked"
    percent, line = progress(items[:4], 10, 4, False)
    per = np.mean([s.seconds for s in items[1:4]])  # the automatic start (frame 0) left out
    assert percent == 40.0 and f"{per:.2f} s/frame" in line and "left" in line
    assert progress([], 10, 0, True)[1].startswith("**starting**")
    assert duration(3725) == "1 h 02 min" and duration(200) == "3 min 20 s"

    debugger = Debugger(server, copied_session(tracked), fine_mesh=False, autoplay=False)
    try:
        debugger._update_progress()
        assert not debugger.retrack_prompt.visible and debugger.retrack_button.color is None
        faster = debugger.session.params.replace_path("search.max_hypotheses", 200)
        debugger.set_params(faster)  # every frame was tracked with the old parameters: re-track?
        debugger._update_progress()
        assert debugger.retrack_prompt.visible
        assert "6 frames were tracked (0-5)" in debugger.retrack_prompt.content
        assert debugger.retrack_button.color == "orange"
        debugger.seek(0)
        debugger.retrack_here()
        debugger._update_progress()
        assert not debugger.retrack_prompt.visible
    finally:
        debugger.close()


def test_the_images_show_the_skeleton_and_detections_over_them(tracked: Session) -> None:
    frame, stored = tracked.recording.frame(3), tracked.store.get(3)
    plain = frame_images(frame, stored, skeleton=False, detections=False)
    skeleton = frame_images(frame, stored, detections=False)
    w = frame.depth.shape[1]
    uv = np.round(frame.intrinsics.project(stored.joints)).astype(int)
    colour = colours.confidence_colours(stored.result.estimate.joint_confidence).astype(int)
    for panel in range(3):  # measured, rendered, residual: each joint at its pixel in its colour
        x0 = panel * (w + 2)
        for j, (u, v) in enumerate(uv):
            near = np.abs(uv - uv[j]).max(axis=1) <= 3  # a neighbour's dot may cover it
            assert np.abs(skeleton[v, x0 + u].astype(int) - colour[near]).max(axis=1).min() <= 40
    drawn = frame_images(frame, stored)
    changed = np.abs(drawn.astype(int) - plain).max(axis=2) > 30
    assert 0.002 < changed.mean() < 0.2  # lines and dots, not a repainted image
    dets = detections_of(stored.result)
    ring = frame_images(frame, stored, skeleton=False)  # detections alone: their class colours
    u, v = np.round(frame.intrinsics.project(dets[0].position)).astype(int)
    patch = ring[v - 5:v + 6, u - 5:u + 6].reshape(-1, 3).astype(int)
    assert np.abs(patch - colours.CLASS_COLOURS[dets[0].label]).max(axis=1).min() <= 40


def test_every_colour_map_has_a_legend_made_from_it() -> None:
    html = legend_html(0.1)
    titles = ("depth", "residual", "segmentation", "joint confidence", "hypothesis score", "detection class",
              "joint error")  # fmt: skip
    assert all(f"<b>{title}" in html for title in titles)
    assert "-100 mm" in html and "+100 mm" in html  # the residual's scale is the truncation's

    def hexes(rgb) -> str:
        return "#" + "".join(f"{int(c):02x}" for c in rgb)

    assert hexes(colours.depth_colours(np.float32(0.5), 0.5, 5.0)) in html  # from the maps themselves
    assert all(hexes(c) in html for c in colours.CLASS_COLOURS.values())
    assert all(hexes(colours.LABEL_COLOURS[k]) in html for k in range(4))


def test_exports_have_one_row_per_frame(tracked: Session, tmp_path: Path) -> None:
    store = ResultStore(N_FRAMES)
    for stored in tracked.store.items()[:-1]:  # the last frame not tracked yet
        store.put(stored)
    csv_path, npz_path = write_tracks(store, tracked.recording, tracked.params, tmp_path, "tiny")
    result = load_result(npz_path)
    assert len(result) == N_FRAMES and result.joint_names == tracked.store.get(0).result.estimate.joint_names
    assert np.isfinite(result.joints[:-1]).all() and np.isnan(result.joints[-1]).all()
    assert list(result.extras["status"]) == ["started"] + ["tracking"] * 4 + ["untracked"]
    first = tracked.store.get(0).result
    confidence = result.extras["joint_confidence"]
    np.testing.assert_allclose(confidence[0], first.estimate.joint_confidence, atol=1e-6)
    assert (confidence[-1] == 0).all() and result.extras["hypotheses"][-1] == 0
    assert result.extras["hypotheses"][0] == first.diagnostics.n_hypotheses
    assert str(result.extras["body_shape"]) == tracked.store.get(4).result.estimate.body_shape.to_json()
    assert result.extras["seconds_search"][1] == tracked.store.get(1).result.diagnostics.timings["search"]
    assert "joints_raw" not in result.extras  # smoothing 0: the joints are the tracker's own
    assert TrackerParams.from_json(result.params) == tracked.params
    lines = csv_path.read_text().splitlines()
    assert len(lines) == N_FRAMES + 1 and lines[0].startswith("frame,time_s,status,head_x,head_y,head_z")
    assert lines[-1].endswith("untracked" + "," * 48)
    row = lines[1].split(",")
    assert np.allclose([float(v) for v in row[3:6]], result.joints[0, 0], atol=1e-5)
    assert joints_csv(track_result(store, tracked.recording, tracked.params), tracked.recording) == "\n".join(
        lines
    ) + "\n"


def test_an_export_goes_through_the_exporters_and_the_marker_evaluation(
    tracked: Session, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tracked.recording
    _, npz = write_tracks(tracked.store, rec, tracked.params, tmp_path, "walk6")
    for fmt, name in (("bvh", "walk6.bvh"), ("gltf", "walk6.glb"), ("csv", "walk6.csv")):
        out = tmp_path / name
        assert tracker_main(["export", str(npz), "--format", fmt, "--recording", str(rec.path),
                             "--out", str(out)]) == 0, capsys.readouterr().err  # fmt: skip
        assert f"wrote {out}" in capsys.readouterr().out
    bvh = (tmp_path / "walk6.bvh").read_text()
    assert bvh.startswith("HIERARCHY") and f"Frames: {N_FRAMES}" in bvh
    assert (tmp_path / "walk6.glb").read_bytes()[:4] == b"glTF"
    assert len((tmp_path / "walk6.csv").read_text().splitlines()) == N_FRAMES + 1

    # Markers on the skin as a marker dataset has them: here the true head, wrists, knees, ankles.
    gt = np.stack([rec.frame(i).gt_joints for i in range(N_FRAMES)])[:, [0, 6, 9, 11, 12, 14, 15]]
    with_markers = tmp_path / "walk6_markers.npz"
    markers = {"gt_markers": gt.astype(np.float32), "gt_marker_ids": np.arange(7, dtype=np.int32)}
    save_recording(with_markers, rec.depth, rec.intrinsics, rec.timestamps, rec.meta, extras=markers)
    assert tracker_main(["evaluate", str(npz), str(with_markers), "--markers", "--fit-frames", "3",
                         "--json"]) == 0, capsys.readouterr().err  # fmt: skip
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["frames"] == N_FRAMES - 3 and metrics["missing"] == 0
    assert metrics["mean_error_mm"] < 100 and metrics["p_at_10cm"] > 0.7, metrics


def test_smoothing_smooths_the_shown_and_exported_joints_not_the_tracker(tracked: Session,
                                                                         tmp_path: Path) -> None:  # fmt: skip
    """Frames 0-2 taken as tracked, 3-5 tracked again with smoothing on: the page shows the joints
    smoothed causally, the export smooths the raw ones the same way, the tracker keeps its own."""
    params = tracked.params.replace_path("smoothing", 0.8)
    session = Session(tracked.recording, params, results=tracked.store.items()[:3])
    try:
        assert session.wait_for(N_FRAMES, 300), session.error
        _, npz = write_tracks(session.store, tracked.recording, params, tmp_path, "smooth")
    finally:
        session.close()
    result = load_result(npz)
    items = session.store.items()
    raw = np.stack([s.result.estimate.joints for s in items]).astype(np.float32)
    np.testing.assert_array_equal(result.extras["joints_raw"], raw)
    expected = smooth_joints(raw, tracked.recording.timestamps, 0.8).astype(np.float32)
    np.testing.assert_array_equal(result.joints, expected)
    assert np.abs(result.joints[3:] - raw[3:]).max() > 1e-3  # the filter did something
    shown = np.stack([s.joints for s in items[3:]])  # what the page drew for the frames it tracked
    np.testing.assert_allclose(shown, result.joints[3:], atol=1e-6)
    assert TrackerParams.from_json(result.params).smoothing == 0.8


def test_colour_maps_show_the_sign_of_the_residual() -> None:
    c = colours.residual_colours(np.array([-0.1, 0.0, 0.1, np.nan], np.float32), 0.1)
    assert c[0, 2] > 200 > c[0, 0]  # body in front of the measurement: blue
    assert (c[1] > 220).all()  # explained: white
    assert c[2, 0] > 200 > c[2, 2]  # body behind or missing: red
    assert (c[3] == 110).all()
    ramp = colours.score_colours(np.array([-5.0, -1.0, -3.0]))
    assert tuple(ramp[1]) == tuple(colours.ramp(np.ones(1))[0])  # best score at the top of the ramp


def test_command_line_refuses_a_missing_recording(capsys) -> None:
    assert main(["/nonexistent/rec.npz"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "/nonexistent/rec.npz" in err[0]


def test_the_debugger_tracks_with_the_solver_unless_told_otherwise() -> None:
    assert debugger_params(None).search.method == "icp"
    assert debugger_params('{"detect": false}').search.method == "icp"
    assert not debugger_params('{"detect": false}').detect
    assert debugger_params('{"search": {"method": "climb"}}').search.method == "climb"
