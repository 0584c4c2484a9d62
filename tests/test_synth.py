"""The synthetic recordings: sensor noise model, scene geometry, bundled files."""

import numpy as np
import pytest
from helpers import RECORDINGS

from tracker.bench.synth import BUNDLED, Scene, SensorModel, measure, plane_depths
from tracker.io.recording import Intrinsics, load_recording


def hi_camera(sensor: SensorModel) -> Intrinsics:
    fx, fy, cx, cy = sensor.intrinsics()
    s = sensor.supersample
    return Intrinsics(fx * s, fy * s, cx * s + 1, cy * s + 1, sensor.width * s, sensor.height * s)


def test_intrinsics_match_the_sr4000_field_of_view() -> None:
    fx, fy, cx, cy = SensorModel().intrinsics()
    assert np.degrees(2 * np.arctan(88 / fx)) == pytest.approx(43.6)
    assert np.degrees(2 * np.arctan(72 / fy)) == pytest.approx(34.6)
    assert (cx, cy) == (87.5, 71.5)


def test_flat_wall_noise_matches_the_model() -> None:
    sensor = SensorModel()
    cam = hi_camera(sensor)
    rng = np.random.default_rng(0)
    z_wall = 2.0
    clean = np.full((cam.height, cam.width), z_wall)
    frames = np.stack([measure(clean, cam, sensor, rng)[0] for _ in range(20)]).astype(float) / 1000
    fx, fy, cx, cy = sensor.intrinsics()
    u, v = np.meshgrid(np.arange(sensor.width), np.arange(sensor.height))
    ray = np.sqrt(((u - cx) / fx) ** 2 + ((v - cy) / fy) ** 2 + 1)
    # Facing wall: range = z * |ray|, incidence cosine = 1 / |ray|; noise is along the ray.
    sigma_z = sensor.range_sigma(z_wall * ray, 1 / ray) / ray
    valid = frames > 0
    dropout = 1 - valid.mean()
    assert 0.006 < dropout < 0.014
    normalised = ((frames - z_wall) / sigma_z)[valid]
    assert abs(normalised.mean()) < 0.05
    assert normalised.std() == pytest.approx(1.0, abs=0.06)
    # 4 mm at 1.3 m, growing with the square of the range.
    assert sensor.range_sigma(np.array(1.3), np.array(1.0)) == pytest.approx(0.004)
    assert sensor.range_sigma(np.array(2.6), np.array(1.0)) == pytest.approx(0.016)


def test_no_return_beyond_five_metres_and_flying_pixels_at_edges() -> None:
    sensor = SensorModel(dropout=0.0)
    cam = hi_camera(sensor)
    rng = np.random.default_rng(1)
    far = measure(np.full((cam.height, cam.width), 5.5), cam, sensor, rng)[0]
    assert not far.any()
    clean = np.full((cam.height, cam.width), 4.0)
    clean[:, : cam.width // 2 + 1] = 2.0  # an edge that cuts pixels
    depth = measure(clean, cam, sensor, rng)[0].astype(float) / 1000
    between = (depth > 2.2) & (depth < 3.8)
    assert between[:, 80:96].any(axis=1).mean() > 0.9  # mixtures along the edge ...
    assert not between[:, :80].any() and not between[:, 96:].any()  # ... and only there


def test_floor_and_wall_of_the_scene() -> None:
    sensor = SensorModel()
    fx, fy, cx, cy = sensor.intrinsics()
    cam = Intrinsics(fx, fy, cx, cy, sensor.width, sensor.height)
    scene = Scene(camera_height_m=1.0, camera_tilt_deg=0.0, wall_distance_m=4.0)
    z = plane_depths(scene, cam)
    assert np.allclose(z[:60], 4.0)  # above the horizon: the wall, straight ahead
    # Bottom row sees the floor 1 m below the camera: z = fy * h / (v - cy).
    assert z[-1, 88] == pytest.approx(fy * 1.0 / (143 - cy))


@pytest.mark.parametrize("name", sorted(BUNDLED))
def test_bundled_recordings_load_and_their_joints_lie_in_the_silhouette(name: str) -> None:
    rec = load_recording(RECORDINGS / f"{name}.npz")
    assert 5.0 <= len(rec) / rec.fps <= 8.0
    assert rec.gt_joints is not None and rec.gt_joints.shape == (len(rec), 16, 3)
    fx, fy, cx, cy = rec.intrinsics.fx, rec.intrinsics.fy, rec.intrinsics.cx, rec.intrinsics.cy
    depth = rec.depth.astype(float) / 1000
    inside, in_view = [], []
    for t in range(len(rec)):
        j = rec.gt_joints[t]
        u = np.round(fx * j[:, 0] / j[:, 2] + cx).astype(int)
        v = np.round(fy * j[:, 1] / j[:, 2] + cy).astype(int)
        ok = (u >= 0) & (u < rec.depth.shape[2]) & (v >= 0) & (v < rec.depth.shape[1])
        hits = np.ones(16, bool)  # a joint outside the image cannot be in the silhouette
        for k in np.flatnonzero(ok):
            patch = depth[t, max(v[k] - 1, 0) : v[k] + 2, max(u[k] - 1, 0) : u[k] + 2]
            # The body surface seen along a joint's ray lies in front of it by at most ~20 cm.
            hits[k] = np.any((patch > j[k, 2] - 0.35) & (patch < j[k, 2] + 0.05))
        inside.append(hits.all())
        in_view.append(ok.mean())
    assert np.mean(inside) > 0.95
    assert np.mean(in_view) > 0.97  # the scenes keep the subject in view
