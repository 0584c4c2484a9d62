"""The Kinect v1-like structured-light measurement of training renders: depth steps that grow with
distance squared, projector shadows on the side away from the projector, segmentation; and the
training's Kinect recordings, which leave its default run as it was."""

from __future__ import annotations

import hashlib
import json

import numpy as np

from tracker.bench.detect_train import KinectSpec, kinect_specs, main, training_specs
from tracker.bench.structured_light import (
    StructuredLight,
    edge_pixels,
    kinect_depth,
    projector_shadow,
    quantised,
)
from tracker.io.recording import Intrinsics
from tracker.observe.detect import MODEL_DIR

K = Intrinsics(285.6, 285.6, 159.5, 119.5, 320, 240)
EXACT = StructuredLight(noise_px=0.0, edge_loss=0.0, dropout=0.0)


def _box_on_wall() -> np.ndarray:
    depth = np.full((240, 320), 4.0)
    depth[100:140, 150:170] = 2.0
    return depth


def test_depth_comes_in_steps_that_grow_with_distance_squared() -> None:
    ramp = np.linspace(1.0, 4.0, 20000)[None, :]
    out = quantised(ramp, EXACT, np.random.default_rng(0))[0]
    assert np.abs(out - ramp[0]).max() < 0.5 * 2.9e-3 * 16 + 1e-6
    for z in (1.5, 2.5, 3.5):
        levels = np.unique(out[np.abs(out - z) < 0.1])
        step = float(np.median(np.diff(levels)))
        assert abs(step - 2.87e-3 * z**2) < 0.1 * 2.87e-3 * z**2, (z, step)
    assert (quantised(np.zeros((2, 2)), EXACT, np.random.default_rng(0)) == 0).all()


def test_the_projector_shadows_the_wall_beside_a_nearer_surface_on_its_far_side() -> None:
    depth = _box_on_wall()
    width = K.fx * EXACT.baseline_m * (1 / 2.0 - 1 / 4.0)  # about 5.4 px
    shadow = projector_shadow(depth, K, EXACT)
    cols = np.flatnonzero(shadow[120])
    assert cols.min() >= 150 - np.ceil(width) - 1 and cols.max() < 150  # on the box's left only
    assert len(cols) >= int(width) - 1 and not shadow[:100].any() and not shadow[140:].any()
    left = projector_shadow(depth, K, StructuredLight(projector_right=False))
    cols = np.flatnonzero(left[120])
    assert cols.min() >= 170 and cols.max() <= 170 + np.ceil(width)  # the other side
    assert not projector_shadow(np.full((10, 10), 2.0), K, EXACT).any()  # a flat wall is all lit


def test_edges_and_segmentation() -> None:
    depth = _box_on_wall()
    edges = edge_pixels(depth, EXACT)
    assert edges[120, 149] and edges[120, 150] and not edges[120, 160] and not edges[10, 10]
    # A floor seen at a grazing angle changes depth fast but disparity evenly: no edge.
    rows = np.arange(240, dtype=float)[:, None] - 119.5
    floor = np.where(rows > 5, 1.1 * K.fy / np.maximum(rows, 1e-9), 0.0) * np.ones((1, 320))
    assert not edge_pixels(floor, EXACT)[130:239].any()
    background = np.full_like(depth, 4.0)
    out = kinect_depth(depth, K, EXACT, np.random.default_rng(1), background)
    assert (out[100:140, 150:170] > 1.9).all() and (out[100:140, 150:170] < 2.1).all()
    assert np.count_nonzero(out) == 40 * 20  # only the person in front of the room is left
    ragged = kinect_depth(depth, K, StructuredLight(edge_loss=1.0, dropout=0.0), np.random.default_rng(1))
    assert ragged[120, 150] == 0 and ragged[120, 160] > 0 and ragged[10, 10] > 0


def test_training_keeps_its_default_recordings_and_adds_kinect_ones_only_when_asked() -> None:
    shipped = json.loads((MODEL_DIR / "detector.json").read_text())["training"]
    specs = training_specs()
    assert shipped["command"] == "python -m tracker.bench.detect_train"
    assert hashlib.sha1("".join(s.key() for s in specs).encode()).hexdigest() == shipped["specs_sha1"]
    kinect = kinect_specs(4)
    assert [s.key() for s in kinect] == [s.key() for s in kinect_specs(4)]  # seeded
    assert all(isinstance(s, KinectSpec) for s in kinect) and {s.segmented for s in kinect} == {True, False}
    assert {s.sensor.width for s in kinect} == {320, 640}
    assert not {s.key() for s in kinect} & {s.key() for s in specs}
    assert main(["--kinect", "2"]) == 2  # a trial never overwrites the shipped model
