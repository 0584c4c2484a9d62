"""Batches shared out among GL renderers in helper processes: same scores, nothing lost."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from helpers import RENDER_CAMERA

from tracker.likelihood.backends import make_renderer
from tracker.likelihood.gl import GLDepthRenderer
from tracker.likelihood.pool import PooledRenderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.skeleton import DOFS, descendants, dof_index

CAMERA = RENDER_CAMERA
MODEL = ErrorModel(truncation_m=0.1, window=1)


@pytest.fixture(scope="module")
def body_scene() -> dict:
    """The body at 3 m, what the camera saw of a nearby pose, and poses to score."""
    body = BodyModel()
    rng = np.random.default_rng(3)
    base = body.standing_state((0.0, 0.0, 3.0))
    seen = base.copy()
    seen[6:] += rng.normal(0.0, 0.1, len(seen) - 6)
    states = np.repeat(base[None], 9, axis=0)
    states[:, 3:] += rng.normal(0.0, 0.15, (9, len(base) - 3))
    arm = descendants(DOFS[dof_index("l_shoulder.rx")].part)
    arm_dofs = [d for d, dof in enumerate(DOFS) if dof.part in arm]
    arm_states = np.repeat(base[None], 7, axis=0)
    arm_states[:, arm_dofs] += rng.normal(0.0, 0.3, (7, len(arm_dofs)))
    with GLDepthRenderer(CAMERA, MODEL, batch=16) as r:
        r.set_mesh(body.tracking_mesh)
        observed = r.render_depth(body.skin_matrices(seen[None]))[0]
        r.set_observation(observed)
        single = {"whole": r.errors(body.skin_matrices(states))}
        base_skin = body.skin_matrices(base[None])[0]
        single["arm"] = r.errors_moving(body.skin_matrices(arm_states), base_skin, arm)
    return {"body": body, "observed": observed, "states": states, "arm_states": arm_states,
            "arm": arm, "base_skin": base_skin, "single": single}


def _pooled(s: dict, processes: int = 2, wait: bool = True) -> PooledRenderer:
    r = make_renderer(CAMERA, MODEL, "gl", batch=16, processes=processes)
    assert isinstance(r, PooledRenderer)
    r.set_mesh(s["body"].tracking_mesh)
    r.set_observation(s["observed"])
    if wait:
        assert r.wait_for_helpers() == processes - 1
    return r


def test_batches_are_scored_here_until_the_helper_is_up(body_scene: dict) -> None:
    """The first frame does not wait for a helper to import and make its GL context; once up it
    gets the mesh and observation sent before, and its share of the next batch."""
    s = body_scene
    with _pooled(s, wait=False) as r:
        m = s["body"].skin_matrices(s["states"])
        before = r.errors(m)
        assert r.helped == 0 and not r.helpers[0].ready
        assert r.wait_for_helpers() == 1
        after = r.errors(m)
        assert r.helped == 4
    np.testing.assert_allclose(before, s["single"]["whole"], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(after, s["single"]["whole"], rtol=1e-5, atol=1e-3)


def test_a_package_in_the_working_directory_does_not_replace_the_helpers(
    body_scene: dict, tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Started from another checkout's directory, the helpers still run this process' code."""
    (tmp_path / "tracker").mkdir()
    (tmp_path / "tracker" / "__init__.py").write_text('raise ImportError("another version")\n')
    monkeypatch.chdir(tmp_path)
    s = body_scene
    with _pooled(s, processes=2) as r:
        whole = r.errors(s["body"].skin_matrices(s["states"]))
        assert r.helped == 4
    np.testing.assert_allclose(whole, s["single"]["whole"], rtol=1e-5, atol=1e-3)


def test_shared_batches_score_as_one_renderer_does(body_scene: dict) -> None:
    s = body_scene
    with _pooled(s, processes=3) as r:
        whole = r.errors(s["body"].skin_matrices(s["states"]))
        arm = r.errors_moving(s["body"].skin_matrices(s["arm_states"]), s["base_skin"], s["arm"])
        assert r.helped == 6 + 4  # 9 = 3 + 3 + 3 and 7 = 3 + 2 + 2: two thirds went to helpers
    # Sums over differently cut regions: equal to float32 rounding, far below one pixel's error.
    np.testing.assert_allclose(whole, s["single"]["whole"], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(arm, s["single"]["arm"], rtol=1e-5, atol=1e-3)
    assert np.ptp(whole) > 1.0  # the poses really differ, so the comparison means something


def test_a_single_pose_is_scored_here(body_scene: dict) -> None:
    s = body_scene
    with _pooled(s) as r:
        one = r.errors(s["body"].skin_matrices(s["states"][:1]))
        assert r.helped == 0
    np.testing.assert_allclose(one, s["single"]["whole"][:1], rtol=1e-5, atol=1e-3)


def test_a_helper_that_dies_loses_nothing(body_scene: dict, caplog: pytest.LogCaptureFixture) -> None:
    s = body_scene
    with _pooled(s) as r:
        m = s["body"].skin_matrices(s["states"])
        r.errors(m)
        helper = r.helpers[0]
        helper.process.kill()
        helper.process.wait()
        with caplog.at_level(logging.WARNING, logger="tracker.likelihood.pool"):
            after = r.errors(m)
        assert "scored in this process" in caplog.text
        assert r.live_helpers() == []
        assert r.helped == 4  # only the first call's share
        np.testing.assert_allclose(after, s["single"]["whole"], rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("when", ["before its answer", "with its answer unread"])
def test_a_helper_whose_parent_is_gone_exits_quietly(when: str) -> None:
    """Killing the app while its helper starts must not leave a traceback on the terminal: the
    helper's answer finds no one to read it, or its next read finds the connection reset, and
    the helper just ends."""
    import socket
    import subprocess
    import sys
    from multiprocessing.connection import Connection

    ours, theirs = socket.socketpair()
    helper = subprocess.Popen([sys.executable, "-m", "tracker.likelihood.pool", str(theirs.fileno())],
                              pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    theirs.close()
    conn = Connection(ours.detach())
    conn.send(("init", CAMERA, MODEL, 16, True))
    if when == "with its answer unread":
        assert conn.poll(60)  # "ready" waits in the socket; closing now resets the connection
    conn.close()
    _, err = helper.communicate(timeout=60)
    assert helper.returncode == 0 and "Traceback" not in err, err


def test_closing_stops_the_helper_processes(body_scene: dict) -> None:
    r = _pooled(body_scene)
    r.errors(body_scene["body"].skin_matrices(body_scene["states"]))
    processes = [h.process for h in r.helpers]
    r.close()
    assert all(p.poll() is not None for p in processes)


def test_one_process_is_the_plain_gl_renderer() -> None:
    with make_renderer(CAMERA, MODEL, "gl", processes=1) as r:
        assert isinstance(r, GLDepthRenderer)


def test_a_helper_that_never_starts_is_dropped(body_scene: dict, monkeypatch: pytest.MonkeyPatch,
                                               caplog: pytest.LogCaptureFixture) -> None:
    s = body_scene
    with _pooled(s, wait=False) as r:
        helper = r.helpers[0]
        monkeypatch.setattr(helper.conn, "poll", lambda timeout: False)  # as if it hung
        monkeypatch.setattr(helper, "started", helper.started - 61.0)  # for over a minute
        with caplog.at_level(logging.WARNING, logger="tracker.likelihood.pool"):
            got = r.errors(s["body"].skin_matrices(s["states"]))
        assert "did not start" in caplog.text
        assert r.live_helpers() == [] and r.helped == 0
        np.testing.assert_allclose(got, s["single"]["whole"], rtol=1e-5, atol=1e-3)
