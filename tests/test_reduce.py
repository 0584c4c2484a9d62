"""The working resolution: large frames reduced by a whole factor, cost fixed, joints unchanged."""

import numpy as np
import pytest
from helpers import INTR, RECORDINGS

from tracker.io.recording import Frame, Intrinsics, load_recording
from tracker.observe.reduce import (
    reduced_depth,
    reduced_frame,
    reduced_intrinsics,
    reduction_factor,
)
from tracker.params import TrackerParams
from tracker.tracker import Tracker

LIGHT = {"init": {"fit_body": False, "limb_restarts": 0}, "render_processes": 1,
         "search": {"method": "icp"}}  # fmt: skip


def test_the_factor_is_the_smallest_that_brings_the_width_within() -> None:
    assert [reduction_factor(w, 176) for w in (176, 160, 177, 320, 352, 512, 640)] == [1, 1, 2, 2, 2, 3, 4]


def test_a_block_becomes_a_depth_one_of_its_pixels_saw() -> None:
    depth = np.array([[1.0, 1.0, 2.0, 0.0, 0.0, 0.0],
                      [3.0, 3.0, np.nan, 0.0, 0.0, 5.0]], np.float32)  # fmt: skip
    out = reduced_depth(depth, 2)
    # A person's edge (1 m) against the wall (3 m): the nearer of the middle two, not their mean;
    # a lone return kept; NaN and 0 are no return; an empty block stays empty.
    assert out.shape == (1, 3)
    assert out.tolist() == [[1.0, 2.0, 5.0]]
    assert reduced_depth(np.full((5, 7), 2.0, np.float32), 2).shape == (2, 3)  # partial blocks dropped


def test_reduced_pixels_back_project_to_the_same_points() -> None:
    k = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    us, vs = np.meshgrid(np.arange(640), np.arange(480))
    depth = (2.0 + 0.002 * us + 0.001 * vs).astype(np.float32)  # a tilted wall, z linear in (u, v)
    small = reduced_intrinsics(k, 4)
    z = reduced_depth(depth, 4)
    assert (small.width, small.height) == (160, 120)
    points = small.backproject(z)
    full = k.backproject(depth)
    # The reduced pixel (u, v) holds one of its block's measured depths; its ray is the block's centre.
    for u, v in ((0, 0), (80, 60), (159, 119)):
        block = full[4 * v : 4 * v + 4, 4 * u : 4 * u + 4].reshape(-1, 3)
        assert np.min(np.linalg.norm(block - points[v, u], axis=1)) < 0.01  # within a pixel's spread
        cu, cv = 4 * u + 1.5, 4 * v + 1.5  # the block's centre in the input
        ray = points[v, u] / points[v, u, 2]
        assert np.allclose(ray[:2], [(cu - k.cx) / k.fx, (cv - k.cy) / k.fy], atol=1e-6)


def test_a_frame_at_twice_the_resolution_tracks_the_same() -> None:
    rec = load_recording(RECORDINGS / "walk.npz")
    frames = [rec.frame(i) for i in range(3)]
    k = frames[0].intrinsics
    double = Intrinsics(2 * k.fx, 2 * k.fy, 2 * k.cx + 0.5, 2 * k.cy + 0.5, 2 * k.width, 2 * k.height)
    params = TrackerParams.from_dict(LIGHT)
    native, large = Tracker(params), Tracker(params)
    try:
        for f in frames:
            a = native.step(f)
            big = Frame(f.index, np.repeat(np.repeat(f.depth, 2, axis=0), 2, axis=1), double, f.time)
            b = large.step(big)
            assert b.diagnostics.reduction == 2 and a.diagnostics.reduction == 1
            assert b.diagnostics.preprocessed.subject_mask.shape == f.depth.shape
            assert a.estimate.status == b.estimate.status != "no_subject"
            assert np.allclose(a.estimate.joints, b.estimate.joints, atol=1e-6)
    finally:
        native.close()
        large.close()


@pytest.mark.parametrize("size", [(640, 480), (320, 240)])
def test_an_empty_large_frame_is_nobody_at_the_working_size(size: tuple[int, int]) -> None:
    w, h = size
    k = Intrinsics(INTR.fx * w / INTR.width, INTR.fy * w / INTR.width, (w - 1) / 2, (h - 1) / 2, w, h)
    tracker = Tracker(TrackerParams.from_dict(LIGHT))
    try:
        r = tracker.step(Frame(0, np.zeros((h, w), np.float32), k, 0.0))
    finally:
        tracker.close()
    assert r.estimate.status == "no_subject"
    n = r.diagnostics.reduction
    assert n == reduction_factor(w, TrackerParams().work_width) > 1
    assert r.diagnostics.preprocessed.subject_mask.shape == (h // n, w // n)


def test_reduced_frame_keeps_a_small_frame_as_it_is() -> None:
    f = Frame(0, np.ones((144, 176), np.float32), INTR, 0.0)
    assert reduced_frame(f, 1) is f
