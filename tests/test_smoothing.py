"""Output smoothing: one-euro filter, causal, no lag on fast motion, written by track."""

import numpy as np
import pytest

import tracker.track as track
from tracker.bench.quality import delay_frames
from tracker.io.recording import Intrinsics, Recording
from tracker.model.shape import BodyShape
from tracker.model.skeleton import N_DOF
from tracker.observe.preprocess import Preprocessed
from tracker.params import TrackerParams
from tracker.result import NO_HYPOTHESES, Diagnostics, Estimate, FrameResult
from tracker.smoothing import JointSmoother, smooth_joints

FPS = 25.0


def _noisy_still(n: int = 200, noise_m: float = 0.005) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.array([0.1, -0.3, 3.0]) + rng.normal(0.0, noise_m, (n, 16, 3))


def _speed_mm(joints: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(joints, axis=0), axis=-1).mean() * 1000)


def test_strength_zero_passes_the_joints_through() -> None:
    joints = _noisy_still(20)
    np.testing.assert_array_equal(smooth_joints(joints, np.arange(20) / FPS, 0.0), joints)


def test_a_still_joint_jitters_less_the_stronger_the_smoothing() -> None:
    joints = _noisy_still()
    times = np.arange(len(joints)) / FPS
    speeds = [_speed_mm(smooth_joints(joints, times, s)[20:]) for s in (0.0, 0.5, 1.0)]
    assert speeds[0] > speeds[1] > speeds[2], speeds
    assert speeds[1] < 0.5 * speeds[0] and speeds[2] < 0.25 * speeds[0], speeds


def test_a_fast_reach_is_followed_with_little_delay() -> None:
    t = np.arange(100) / FPS
    wrist = np.zeros((100, 1, 3))
    wrist[:, 0, 0] = 0.5 * np.sin(2 * np.pi * 0.8 * t)  # up to 2.5 m/s
    wrist[:, 0, 2] = 3.0
    smoothed = smooth_joints(wrist, t, 1.0)
    assert delay_frames(smoothed[10:], wrist[10:]) < 1.0
    # A plain low-pass at the filter's resting cut-off would trail by several frames.
    tau = 1.0 / (2 * np.pi * 0.4)
    alpha = 1.0 / (1.0 + tau * FPS)
    plain = wrist.copy()
    for i in range(1, len(plain)):
        plain[i] = plain[i - 1] + alpha * (wrist[i] - plain[i - 1])
    assert delay_frames(plain[10:], wrist[10:]) > 3.0


def test_the_filter_is_causal_and_restarts_after_a_gap() -> None:
    joints = _noisy_still(30)
    times = np.arange(30) / FPS
    changed = joints.copy()
    changed[20:] += 1.0
    a, b = smooth_joints(joints, times, 0.7), smooth_joints(changed, times, 0.7)
    np.testing.assert_array_equal(a[:20], b[:20])
    gap = joints.copy()
    gap[10:13] = np.nan
    out = smooth_joints(gap, times, 0.7)
    assert np.isnan(out[10:13]).all()
    np.testing.assert_array_equal(out[13], gap[13])  # the first frame back is taken as it is


def test_strength_outside_0_1_is_refused() -> None:
    with pytest.raises(ValueError, match="smoothing"):
        TrackerParams.from_dict({"smoothing": 1.5})
    with pytest.raises(ValueError, match="within"):
        JointSmoother(-0.1)


def test_track_writes_smoothed_joints_raw_joints_and_confidence(monkeypatch: pytest.MonkeyPatch) -> None:
    n = 40
    raw = _noisy_still(n).astype(np.float32)
    conf = np.linspace(0.0, 1.0, 16)

    blank = np.zeros((4, 4))
    nothing = Preprocessed(blank > 0, None, (), blank.astype(np.uint8), blank > 0, blank.astype(np.float32),
                           np.zeros((0, 3), np.float32), {})  # fmt: skip

    def fake_frames(recording, params):
        for i in range(n):
            estimate = Estimate(i, i / FPS, "tracking", np.zeros(N_DOF), raw[i], conf, BodyShape(), 0.0, 0.0,
                                None)  # fmt: skip
            diagnostics = Diagnostics(NO_HYPOTHESES, 1, [], [], [], None, None, None, 0.0, 0.0, nothing)
            yield FrameResult(estimate, diagnostics), 0.01

    monkeypatch.setattr(track, "track_frames", fake_frames)
    rec = Recording(depth=np.zeros((n, 4, 4), np.uint16), intrinsics=Intrinsics(4.0, 4.0, 1.5, 1.5, 4, 4),
                    timestamps=np.arange(n) / FPS,
                    meta={"sensor": "x", "fps": FPS, "source": "test"})  # fmt: skip
    plain = track.track_recording(rec, TrackerParams())
    np.testing.assert_array_equal(plain.joints, raw)
    assert "joints_raw" not in plain.extras
    assert plain.extras["joint_confidence"].shape == (n, 16)
    assert plain.extras["joint_confidence"].dtype == np.float32
    np.testing.assert_allclose(plain.extras["joint_confidence"][3], conf, atol=1e-6)
    smooth = track.track_recording(rec, TrackerParams(smoothing=0.8))
    np.testing.assert_array_equal(smooth.extras["joints_raw"], raw)
    assert _speed_mm(smooth.joints[10:]) < 0.3 * _speed_mm(raw[10:])
