"""The model-based tracker: likelihood, prior, hill climbing, automatic start, track."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import INTR, RECORDINGS, REPO, SENSOR

import tracker.track as track_module
from tracker.bench.synth import Scene, plane_depths
from tracker.io.recording import JOINT_NAMES, load_recording, save_recording
from tracker.io.results import load_result
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.depth import DepthLikelihood
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.limb_poses import LIMB_LIBRARY
from tracker.model.skeleton import BODY_CHAIN, LOWER, N_DOF, UPPER, dof_index
from tracker.params import DynamicsParams, InitParams, LikelihoodParams, SearchParams, TrackerParams
from tracker.search.climb import hill_climb
from tracker.search.prior import log_prior, predict
from tracker.track import track_recording


@pytest.fixture(scope="module")
def renderer(model: BodyModel):
    r = make_renderer(INTR, ErrorModel(), "gl", batch=16)
    r.set_mesh(model.display_mesh)
    yield r
    r.close()


def pose(model: BodyModel) -> np.ndarray:
    s = model.standing_state(position=(0.05, 0.1, 3.0), yaw=0.3)
    s[dof_index("l_shoulder.rz")] = 0.4
    s[dof_index("r_elbow.flex")] = 1.2
    s[dof_index("l_hip.rx")] = -0.4
    s[dof_index("l_knee.flex")] = 0.6
    return s


def test_search_recovers_a_known_pose_from_a_perturbed_start(model: BodyModel, renderer) -> None:
    truth = pose(model)
    observed = renderer.render_depth(model.skin_matrices(truth[None]))[0]
    lik = DepthLikelihood(INTR, LikelihoodParams(), "gl", batch=64)
    lik.set_mesh(model.tracking_mesh)
    lik.set_frame(observed)
    rng = np.random.default_rng(0)
    start = truth.copy()
    start[:3] += rng.normal(0, 0.04, 3)
    start[3:] += rng.normal(0, 0.08, N_DOF - 3)
    start = np.clip(start, LOWER, UPPER)
    tried: list[np.ndarray] = []

    def objective(states: np.ndarray) -> np.ndarray:
        tried.append(states)
        return lik.log_likelihood(model.skin_matrices(states))

    s = SearchParams(coarse_rot_rad=0.3, coarse_trans_m=0.08, max_passes=6, min_gain=0.5,
                     max_hypotheses=20000)
    result = hill_climb(objective, start, BODY_CHAIN, s, limb_library=LIMB_LIBRARY)
    lik.close()
    err = np.linalg.norm(model.joints(result.state[None])[0] - model.joints(truth[None])[0], axis=1)
    start_err = np.linalg.norm(model.joints(start[None])[0] - model.joints(truth[None])[0], axis=1)
    assert start_err.max() > 0.08  # the start really was off
    assert err.max() < 0.03, np.round(err, 3)
    # The objective never decreases across passes, and no hypothesis left the joint limits.
    assert all(b >= a for a, b in zip(result.pass_scores, result.pass_scores[1:], strict=False))
    every = np.concatenate(tried)
    assert np.all(every >= LOWER - 1e-12) and np.all(every <= UPPER + 1e-12)


def test_prior_prefers_constant_velocity(model: BodyModel) -> None:
    dyn = DynamicsParams(velocity_damping=1.0)
    prev = model.standing_state()
    vel = np.zeros(N_DOF)
    vel[0], vel[dof_index("l_knee.flex")] = 0.03, 0.1
    steady = prev + vel
    scores = log_prior(np.stack([steady, prev, prev + 2 * vel, prev - vel]), prev, vel, dyn)
    assert scores[0] == pytest.approx(0.0)
    assert np.all(scores[1:] < scores[0])
    assert np.allclose(predict(prev, vel, dyn), steady)
    # A full turn of yaw is no motion at all.
    turned = steady.copy()
    turned[3] += 2 * np.pi
    assert log_prior(turned[None], prev, vel, dyn)[0] == pytest.approx(0.0)


def test_likelihood_counts_both_kinds_of_mismatch(model: BodyModel, renderer) -> None:
    truth = pose(model)
    observed = renderer.render_depth(model.skin_matrices(truth[None]))[0]
    lik = DepthLikelihood(INTR, LikelihoodParams(window=0), "gl", batch=16)
    lik.set_mesh(model.tracking_mesh)
    lik.set_frame(observed)
    far = truth.copy()
    far[0] += 5.0  # body entirely out of view: every subject pixel unexplained
    shifted = truth.copy()
    shifted[0] += 0.05
    ll = lik.log_likelihood(model.skin_matrices(np.stack([truth, shifted, far])))
    t, b = lik.params.truncation_m, lik.params.scale_m
    assert ll[2] == pytest.approx(-t / b * np.count_nonzero(observed), rel=1e-4)
    assert ll[0] > ll[1] > ll[2]
    lik.close()


def make_leaving_recording(path: Path, model: BodyModel, renderer) -> np.ndarray:
    """A person standing, stepping out of view (frames 4-6), coming back; floor and wall."""
    scene = Scene(camera_height_m=1.0, camera_tilt_deg=0.0, wall_distance_m=4.5)
    background = plane_depths(scene, INTR)
    n = 12
    states = np.repeat(model.standing_state(position=(0.0, 0.07, 3.0))[None], n, axis=0)
    states[:, dof_index("l_shoulder.rz")] += 0.3 * np.sin(np.arange(n) / 3)
    states[4:7, 0] = 4.0  # far off to the side: out of the image
    body = renderer.render_depth(model.skin_matrices(states))
    depth = np.where((body > 0) & (body < background), body, background)
    rng = np.random.default_rng(3)
    noisy = depth + rng.normal(0, 0.004, depth.shape) * (depth > 0)
    gt = model.joints(states).astype(np.float32)
    gt[4:7] = np.nan
    save_recording(
        path, depth=np.round(noisy * 1000).astype(np.uint16), intrinsics=SENSOR.intrinsics(),
        timestamps=np.arange(n) / 25.0, meta={"sensor": "test", "fps": 25.0, "source": "test"},
        gt_joints=gt, gt_joint_names=list(JOINT_NAMES),
    )
    return gt


def fast_params() -> TrackerParams:
    return TrackerParams(
        init=InitParams(fit_body=False, limb_restarts=0),  # arms near standing: no limb to find again
        search=SearchParams(max_passes=2, max_hypotheses=1500),
    )


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tracker", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=300)


@pytest.fixture(scope="module")
def leaving(tmp_path_factory: pytest.TempPathFactory, model, renderer) -> tuple[Path, Path, np.ndarray]:
    """The leaving recording tracked once, by `python -m tracker track` (which runs
    track_recording): (recording, result, ground truth) for the tests of what the track holds."""
    folder = tmp_path_factory.mktemp("leaving")
    path = folder / "leaving.npz"
    gt = make_leaving_recording(path, model, renderer)
    params = folder / "p.json"
    # The solver: these tests are of what a track holds, not of the search, and it is quicker.
    params.write_text(fast_params().replace_path("search.method", "icp").to_json())
    out = folder / "result.npz"
    p = run_cli("track", str(path), "--out", str(out), "--params", str(params), "--quiet")
    assert p.returncode == 0, p.stderr
    return path, out, gt


def test_track_gives_nan_rows_when_nobody_is_there_and_recovers(leaving) -> None:
    _, out, gt = leaving
    result = load_result(out)
    assert np.isnan(result.joints[4:7]).all()
    assert np.isfinite(result.joints[:4]).all() and np.isfinite(result.joints[7:]).all()
    err = np.linalg.norm(result.joints - gt, axis=2)
    assert np.nanmean(err[:4]) < 0.06
    assert np.nanmean(err[8:]) < 0.06  # started again once the person came back
    assert list(result.extras["status"][3:8]) == ["tracking"] + ["no_subject"] * 3 + ["started"]


def test_observing_the_next_frame_while_tracking_changes_no_result(leaving, monkeypatch) -> None:
    """Tracked with the next frame observed in a second process (as recordings longer than
    PIPELINE_MIN_FRAMES are), the joints are those the command line wrote for this short one,
    one frame at a time, through the person leaving, the empty frames and the start again."""
    path, out, _ = leaving
    monkeypatch.setattr(track_module, "PIPELINE_MIN_FRAMES", 0)
    params = TrackerParams.from_json((out.parent / "p.json").read_text())
    assert params.pipelined
    observed_ahead = track_recording(load_recording(path), params)
    np.testing.assert_array_equal(observed_ahead.joints, load_result(out).joints)


def test_cli_refuses_malformed_input_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "cut.npz"
    bad.write_bytes((RECORDINGS / "reach.npz").read_bytes()[:5000])
    out = tmp_path / "result.npz"
    p = run_cli("track", str(bad), "--out", str(out), "--quiet")
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "truncated" in p.stderr
    assert not out.exists()
    params = tmp_path / "p.json"
    params.write_text('{"search": {"max_passes": 0}}')
    p = run_cli("track", str(RECORDINGS / "reach.npz"), "--out", str(out), "--params", str(params))
    assert p.returncode == 2 and "max_passes" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_cli_track_and_evaluate_a_short_recording(leaving) -> None:
    path, out, _ = leaving
    p = run_cli("evaluate", str(out), str(path), "--json")
    assert p.returncode == 0, p.stderr
    metrics = json.loads(p.stdout)
    assert metrics["frames"] == 9 and metrics["p_at_10cm"] > 0.9


def test_tracking_mesh_size_is_a_parameter_that_can_change_live() -> None:
    from tracker.tracker import Tracker

    params = TrackerParams.from_dict({"likelihood": {"mesh_faces": 1000}})
    tracker = Tracker(params)
    assert abs(len(tracker.model.tracking_mesh.faces) - 1000) <= 10
    shape = tracker.model.shape
    tracker.set_params(params.replace_path("likelihood.mesh_faces", 1500))
    assert abs(len(tracker.model.tracking_mesh.faces) - 1500) <= 10
    assert tracker.model.shape == shape
    tracker.close()


def test_search_scores_are_the_objective_of_the_states_they_name(monkeypatch: pytest.MonkeyPatch) -> None:
    """The scores the fast paths give (moving parts only, cropped tiles) must not drift from the
    full objective over a climb: at most one pixel at an exact triangle edge (5 nats) apart."""
    import tracker.search.climb as search
    import tracker.tracker as tracker_module

    gaps = []

    def checked_climb(objective, start, *args, **kw):
        result = search.hill_climb(objective, start, *args, **kw)
        gaps.append(result.score - float(objective(result.state[None])[0]))
        return result

    monkeypatch.setattr(tracker_module, "hill_climb", checked_climb)
    rec = load_recording(RECORDINGS / "walk.npz")
    # The default search (moving parts drawn alone, cropped tiles) after a start without the body
    # fit and the limb restarts, whose climbs are the same kind and would only add time.
    quick_start = TrackerParams.from_dict({"init": {"fit_body": False, "limb_restarts": 0}})
    tracker = tracker_module.Tracker(quick_start)
    for i in range(2):  # the automatic start (several climbs) and one tracked frame
        tracker.step(rec.frame(i))
    tracker.close()
    assert len(gaps) >= 3
    assert max(abs(g) for g in gaps) < 5.5
