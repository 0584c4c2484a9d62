"""Recordings of a person standing still in front of a camera placed anywhere, with ground truth.

What the quality checks need and motion clips do not give: the same still pose in every frame
with fresh sensor noise (so any movement of the estimate is jitter), and cameras rolled to
portrait, which the scene generator does not model: the landscape measurement is turned in
whole quarter turns, images, intrinsics and ground truth together. Rendering and the sensor
model are tracker.bench.synth's.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.bench.synth import Scene, SensorModel, measure, plane_depths
from tracker.io.recording import JOINT_NAMES, Intrinsics, save_recording
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import ErrorModel
from tracker.model.body import BodyModel
from tracker.model.skeleton import BODY_TO_CAMERA
from tracker.model.skin import skin_vertices
from tracker.observe.camera_setup import turn_images, turn_intrinsics, turn_matrix


def standing_state(model: BodyModel, scene: Scene) -> np.ndarray:
    """Upright on the floor of `scene`, arms down, `scene.subject_distance_m` from the camera
    along the floor, turned by `scene.heading_deg` from facing it."""
    rot, centre = scene.world_to_camera()
    up = rot @ np.array([0.0, 1.0, 0.0])
    state = model.standing_state(position=rot @ (np.array([0.0, 1.0, scene.subject_distance_m]) - centre))
    # Facing the camera (world -z), the subject's left is world -x: body to world is diag(-1, 1, -1).
    heading = Rotation.from_euler("y", np.radians(scene.heading_deg)).as_matrix()
    target = rot @ np.diag([-1.0, 1.0, -1.0]) @ heading
    state[3:6] = Rotation.from_matrix(BODY_TO_CAMERA.T @ target).as_euler("YXZ")
    vertices = skin_vertices(model.tracking_mesh, model.skin_matrices(state[None]))[0]
    state[:3] -= up * float((vertices @ up).min() + scene.camera_height_m)  # soles on the floor
    return state


def render_still(model: BodyModel, state: np.ndarray, scene: Scene, sensor: SensorModel, frames: int,
                 seed: int, fine: bool = True) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """`frames` measurements (uint16 mm, (T, H, W)) of one pose in the room, each with fresh noise,
    and the pose's (16, 3) joints. `fine`: draw the display mesh (as the generator does) rather
    than the coarse tracking mesh, which is quicker to build."""
    k = sensor.intrinsics()
    s = sensor.supersample
    hi = Intrinsics(k[0] * s, k[1] * s, k[2] * s + (s - 1) / 2, k[3] * s + (s - 1) / 2,
                    sensor.width * s, sensor.height * s)  # fmt: skip
    renderer = make_renderer(hi, ErrorModel(), backend="gl", batch=1)
    renderer.set_mesh(model.display_mesh if fine else model.tracking_mesh)
    body = renderer.render_depth(model.skin_matrices(state[None]))[0]
    renderer.close()
    background = plane_depths(scene, hi)
    clean = np.where((body > 0) & ((body < background) | (background == 0)), body, background)
    rng = np.random.default_rng(seed)
    depth = np.stack([measure(clean, hi, sensor, rng)[0] for _ in range(frames)])
    return depth, model.joints(state[None])[0]


def still_recording(path: Path, scene: Scene, frames: int, seed: int = 0, turns: int = 0,
                    sensor: SensorModel | None = None, fine: bool = True) -> dict:  # fmt: skip
    """Write a recording of the subject of `scene` standing still, the camera turned `turns`
    quarter turns clockwise about its axis (1: portrait, the floor on the image's left); returns
    its meta."""
    sensor = sensor or SensorModel()
    model = BodyModel(scene.subject_shape)
    depth, joints = render_still(model, standing_state(model, scene), scene, sensor, frames, seed, fine)
    k = sensor.intrinsics()
    intr = turn_intrinsics(Intrinsics(*k, sensor.width, sensor.height), turns)
    gt = np.repeat((joints @ turn_matrix(turns).T)[None], frames, axis=0).astype(np.float32)
    meta = {"sensor": "SR4000 (simulated)", "fps": sensor.fps, "source": "synthetic, standing still",
            "seed": seed, "quarter_turns": turns,
            "scene": {k: v for k, v in asdict(scene).items() if k != "subject_shape"}}  # fmt: skip
    save_recording(path, depth=turn_images(depth, turns), intrinsics=intr.as_array(),
                   timestamps=np.arange(frames) / sensor.fps, meta=meta, gt_joints=gt,
                   gt_joint_names=np.array(JOINT_NAMES))  # fmt: skip
    return meta
