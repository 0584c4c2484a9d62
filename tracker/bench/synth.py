"""Synthetic time-of-flight recordings with ground truth, made from motion-capture clips.

A clip is retargeted onto a body (whose measurements need not be the tracker's), placed in a
room with a floor and a back wall in front of a SwissRanger SR4000-like camera, rendered at
3x3 sub-pixels and turned into a measurement by a time-of-flight sensor model:

- a pixel seeing two surfaces (a depth edge) returns their amplitude-weighted mean range,
  which is where "flying pixels" between foreground and background come from;
- Gaussian range noise along the ray, sigma = 4 mm at 1.3 m growing with range squared and
  with 1 / cos(incidence) at grazing angles;
- about 1% random dropouts, dropouts at extreme grazing angles, no return beyond 5 m.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tracker.bench.bvh import load_motion
from tracker.bench.retarget import retarget
from tracker.io.recording import JOINT_NAMES, Intrinsics, save_recording
from tracker.likelihood.backends import make_renderer
from tracker.likelihood.render import DepthRenderer, ErrorModel
from tracker.model.body import BodyModel
from tracker.model.shape import BodyShape
from tracker.model.skeleton import dof_index
from tracker.model.skin import skin_vertices


@dataclass(frozen=True)
class SensorModel:
    """An SR4000-like time-of-flight camera and its errors."""

    width: int = 176
    height: int = 144
    hfov_deg: float = 43.6
    vfov_deg: float = 34.6
    fps: float = 25.0
    noise_m: float = 0.004  # range noise sigma at noise_range_m, facing the camera
    noise_range_m: float = 1.3
    min_cos: float = 0.15  # grazing incidence beyond this no longer adds noise: it drops out
    dropout_cos: float = 0.06  # returns at grazing angles below this cosine are lost
    dropout: float = 0.01  # fraction of pixels with no return at random
    max_range_m: float = 5.0
    supersample: int = 3
    mixing_gap_m: float = 0.05  # sub-pixel depth spread above which a pixel is a mixture

    def intrinsics(self) -> np.ndarray:
        """fx, fy, cx, cy with pixel centres at integer coordinates."""
        fx = (self.width / 2) / math.tan(math.radians(self.hfov_deg / 2))
        fy = (self.height / 2) / math.tan(math.radians(self.vfov_deg / 2))
        return np.array([fx, fy, (self.width - 1) / 2, (self.height - 1) / 2])

    def range_sigma(self, range_m: np.ndarray, cos_incidence: np.ndarray) -> np.ndarray:
        """Standard deviation (metres) of the measured range."""
        grazing = np.maximum(cos_incidence, self.min_cos)
        return self.noise_m * (range_m / self.noise_range_m) ** 2 / grazing


@dataclass(frozen=True)
class Scene:
    """Where camera, floor, wall and subject stand (world: y up, floor at y = 0)."""

    camera_height_m: float = 1.1
    camera_tilt_deg: float = 8.0  # downward
    subject_distance_m: float = 2.8  # mean pelvis distance along the floor
    wall_distance_m: float = 4.6  # back wall, from the camera along the floor
    heading_deg: float = 0.0  # extra turn of the clip about the vertical; 0 faces the camera
    max_travel_m: float = 1.5  # a longer pelvis path is shortened (the feet slide) to stay in view
    subject_shape: BodyShape = field(default_factory=BodyShape)

    def world_to_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Rotation R and camera centre C with p_cam = R (p_world - C)."""
        flip = np.diag([-1.0, -1.0, 1.0])  # looking along +z: camera x = -world x, y = -world y
        a = math.radians(self.camera_tilt_deg)
        # Tilting down turns the optical axis toward -y_world: rotate about camera x.
        tilt = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        return tilt @ flip, np.array([0.0, self.camera_height_m, 0.0])


def plane_depths(scene: Scene, camera: Intrinsics) -> np.ndarray:
    """z depth (metres) of the floor and back wall at every pixel; 0 where the ray misses both."""
    rot, centre = scene.world_to_camera()
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays_cam = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1
    )
    rays = rays_cam @ rot  # world directions, each with unit camera z
    best = np.full(u.shape, np.inf)
    for normal, offset in (((0.0, 1.0, 0.0), 0.0), ((0.0, 0.0, -1.0), scene.wall_distance_m)):
        n = np.array(normal)
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(centre @ n + offset) / denom
        hit = (denom < -1e-9) & (t > 0)
        best = np.where(hit & (t < best), t, best)
    return np.where(np.isfinite(best), best, 0.0)


def measure(
    clean: np.ndarray, camera_hi: Intrinsics, sensor: SensorModel, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Super-sampled clean z (Hs x Ws metres, 0 = nothing) -> depth and amplitude (H x W uint16)."""
    s = sensor.supersample
    h, w = sensor.height, sensor.width
    # 1. Range and incidence of every sub-sample.
    u, v = np.meshgrid(np.arange(camera_hi.width), np.arange(camera_hi.height))
    rays = np.stack(
        [(u - camera_hi.cx) / camera_hi.fx, (v - camera_hi.cy) / camera_hi.fy, np.ones(u.shape)], -1
    )
    ray_len = np.linalg.norm(rays, axis=-1)
    pts = rays * clean[..., None]
    normal = np.cross(_smooth_side_gradient(pts, 1), _smooth_side_gradient(pts, 0))
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12
    cos_inc = np.abs(np.sum(normal * rays, axis=-1)) / ray_len
    rng_m = clean * ray_len
    present = clean > 0
    # 2. Each pixel returns the amplitude-weighted mean range of its sub-samples.
    amp_hi = np.where(present, cos_inc / np.maximum(rng_m, 1e-3) ** 2, 0.0)
    blocks = lambda a: a.reshape(h, s, w, s).transpose(0, 2, 1, 3).reshape(h, w, s * s)  # noqa: E731
    amp_b, range_b, cos_b, z_b = blocks(amp_hi), blocks(rng_m), blocks(cos_inc), blocks(clean)
    total = amp_b.sum(-1)
    mixed = (amp_b * range_b).sum(-1) / np.maximum(total, 1e-12)
    centre = s * s // 2
    zc, rc = z_b[..., centre], range_b[..., centre]
    spread = np.where(z_b > 0, z_b, np.nan)
    with np.errstate(invalid="ignore"):
        is_edge = (np.nanmax(spread, -1) - np.nanmin(spread, -1)) > sensor.mixing_gap_m
    measured_range = np.where(is_edge, mixed, np.where(zc > 0, rc, mixed))
    cos_pix = np.where(
        is_edge, (amp_b * cos_b).sum(-1) / np.maximum(total, 1e-12), cos_b[..., centre]
    )
    # 3. Noise along the ray, then back to z.
    noisy = measured_range + rng.normal(size=(h, w)) * sensor.range_sigma(measured_range, cos_pix)
    pix_ray = ray_len.reshape(h, s, w, s)[:, s // 2, :, s // 2]
    z = noisy / pix_ray
    # 4. Lost returns.
    lost = (total <= 0) | (measured_range > sensor.max_range_m) | (cos_pix < sensor.dropout_cos)
    lost |= rng.random((h, w)) < sensor.dropout
    depth = np.where(lost, 0, np.clip(np.round(z * 1000.0), 1, 65535)).astype(np.uint16)
    amplitude = np.clip(total / (s * s) * 4000.0 * (1 + 0.02 * rng.normal(size=(h, w))), 0, 65535)
    return depth, np.where(lost, 0, amplitude).astype(np.uint16)


def _mean_facing(names: tuple[str, ...], positions: np.ndarray) -> float:
    """Mean heading of the clip about the vertical: 0 when the subject faces +Z (radians)."""
    hips = positions[:, names.index("l_hip")] - positions[:, names.index("r_hip")]
    angles = np.arctan2(-hips[:, 2], hips[:, 0])
    return float(np.arctan2(np.sin(angles).mean(), np.cos(angles).mean()))


def _smooth_side_gradient(pts: np.ndarray, axis: int) -> np.ndarray:
    """Per-pixel surface tangent along `axis`, taken on the side with the smaller depth step, so
    normals at a depth edge belong to the surface the pixel is on, not to the jump."""
    fwd = np.diff(pts, axis=axis, append=np.take(pts, [-1], axis=axis))
    bwd = np.diff(pts, axis=axis, prepend=np.take(pts, [0], axis=axis))
    use_fwd = np.abs(fwd[..., 2]) < np.abs(bwd[..., 2])
    both_zero = np.all(fwd == 0, axis=-1)
    return np.where(
        (use_fwd & ~both_zero)[..., None] | np.all(bwd == 0, axis=-1)[..., None], fwd, bwd
    )


def place_motion(names: tuple[str, ...], positions: np.ndarray, scene: Scene) -> np.ndarray:
    """Clip landmarks (T x L x 3, Y up) -> camera frame, turned to face the camera on average
    (plus `scene.heading_deg`), pelvis path centred `scene.subject_distance_m` away and no
    longer than `scene.max_travel_m` along either floor axis."""
    rot, centre = scene.world_to_camera()
    a = math.radians(180.0 + scene.heading_deg) - _mean_facing(names, positions)
    turn = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    world = positions @ turn.T
    pelvis = world[:, names.index("pelvis")]
    offset = pelvis - pelvis.mean(axis=0)
    offset[:, 1] = 0.0
    travel = float(np.ptp(offset[:, [0, 2]], axis=0).max())
    if travel > scene.max_travel_m:
        world = world - (1 - scene.max_travel_m / travel) * offset[:, None, :]
    mean = world[:, names.index("pelvis")].mean(axis=0)
    world = world + np.array([-mean[0], 0.0, scene.subject_distance_m - mean[2]])
    return (world - centre) @ rot.T


@dataclass(frozen=True)
class Box:
    """A box resting in the room, sides along the floor axes; metres, world frame: `lateral_m`
    to the camera's right, `distance_m` from the camera along the floor (both to its centre)."""

    lateral_m: float
    distance_m: float
    width_m: float
    height_m: float
    depth_m: float
    bottom_m: float = 0.0  # height of its underside above the floor


@dataclass(frozen=True)
class Bystander:
    """A second person standing still in the room: clutter with a human shape, no ground truth."""

    lateral_m: float
    distance_m: float
    height_m: float = 1.65
    heading_deg: float = 0.0  # 0 faces the camera


@dataclass(frozen=True)
class Excursion:
    """The subject moves sideways out of view and back: a root offset along the camera's x that
    ramps up from frame `start` over `ramp` frames, holds `hold` frames, then ramps back."""

    start: int
    ramp: int
    hold: int
    lateral_m: float

    def offsets(self, n: int) -> np.ndarray:
        """(n,) sideways offset of each frame, metres."""
        t = np.arange(n, dtype=np.float64)
        up = np.clip((t - self.start + 1) / self.ramp, 0.0, 1.0)
        down = np.clip((t - self.start - self.ramp - self.hold + 1) / self.ramp, 0.0, 1.0)
        return self.lateral_m * (up - down)


@dataclass(frozen=True)
class Props:
    """What a hard scene adds to a generated recording; the empty default adds nothing.

    seated_frames > 0: the subject sits on a chair (a box made to fit) that long, then stands up
    over `stand_up_frames` into the motion, which goes on from there.
    """

    boxes: tuple[Box, ...] = ()
    bystander: Bystander | None = None
    excursion: Excursion | None = None
    seated_frames: int = 0
    stand_up_frames: int = 12


SEATED_HIP_FLEX_RAD = -1.45  # thighs forward, about level
SEATED_KNEE_FLEX_RAD = 1.45  # shins about vertical
SEAT_BELOW_HIP_M = 0.1  # from the hip joints down to the seat (flesh of the thigh)
SEAT_AHEAD_OF_HIPS_M = 0.12  # the seat's centre lies under the thighs
SEAT_BEHIND_M = 0.3  # seated this far behind where the motion stands: standing up steps forward


def box_depths(boxes: tuple[Box, ...], scene: Scene, camera: Intrinsics) -> np.ndarray:
    """z depth (metres) of the nearest box at every pixel; 0 where the ray misses them all."""
    rot, centre = scene.world_to_camera()
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays_cam = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1
    )
    rays = rays_cam @ rot  # world directions with unit camera z, so the ray parameter is z
    best = np.full(u.shape, np.inf)
    for box in boxes:  # slabs: the ray is inside the box between the largest entry and the smallest exit
        x = -box.lateral_m  # world x points to the camera's left
        lo = np.array([x - box.width_m / 2, box.bottom_m, box.distance_m - box.depth_m / 2])
        hi = np.array([x + box.width_m / 2, box.bottom_m + box.height_m, box.distance_m + box.depth_m / 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - centre) / rays, (hi - centre) / rays
        enter = np.nanmax(np.minimum(t1, t2), axis=-1)
        leave = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (enter <= leave) & (enter > 0)
        best = np.where(hit & (enter < best), enter, best)
    return np.where(np.isfinite(best), best, 0.0)


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per pixel the nearer of two depth images (0 = nothing there)."""
    both = (a > 0) & (b > 0)
    return np.where(both, np.minimum(a, b), np.maximum(a, b))


def _camera_point(scene: Scene, lateral_m: float, height_m: float, distance_m: float) -> np.ndarray:
    rot, centre = scene.world_to_camera()
    return rot @ (np.array([-lateral_m, height_m, distance_m]) - centre)


def _bystander_depth(person: Bystander, scene: Scene, renderer: DepthRenderer) -> np.ndarray:
    """The still second person's depth image (0 where not seen), drawn with its own body."""
    model = BodyModel(BodyShape.for_height(person.height_m))
    position = _camera_point(scene, person.lateral_m, 1.0, person.distance_m)
    state = model.standing_state(position=position, yaw=np.radians(person.heading_deg))
    state = _stand_on_floor(model, state[None], scene)
    renderer.set_mesh(model.display_mesh)
    return renderer.render_depth(model.skin_matrices(state))[0]


def sway_motion(model: BodyModel, scene: Scene, n: int) -> np.ndarray:
    """N x D states of a person standing `scene.subject_distance_m` away, turned by
    `scene.heading_deg`, swinging the arms and shifting weight: a motion without a clip, for
    recordings short enough to generate in tests."""
    position = _camera_point(scene, 0.0, 1.0, scene.subject_distance_m)
    states = np.repeat(model.standing_state(position=position, yaw=np.radians(scene.heading_deg))[None], n, 0)
    t = np.arange(n, dtype=np.float64)
    states[:, dof_index("l_shoulder.rz")] += 0.5 * np.sin(t / 3)
    states[:, dof_index("r_shoulder.rx")] -= 0.6 * (1 - np.cos(t / 4))
    states[:, dof_index("r_elbow.flex")] += 0.5 * (1 - np.cos(t / 4))
    states[:, dof_index("l_hip.rx")] -= 0.2 * (1 - np.cos(t / 5))
    states[:, dof_index("l_knee.flex")] += 0.3 * (1 - np.cos(t / 5))
    states[:, 0] += 0.05 * np.sin(t / 6)
    return _stand_on_floor(model, states, scene)


def _apply_path(model: BodyModel, states: np.ndarray, scene: Scene,
                props: Props) -> tuple[np.ndarray, Box | None]:  # fmt: skip
    """The subject's states with the props' seated start and excursion, and the chair if any."""
    states = states.copy()
    chair = None
    if props.seated_frames > 0:
        states, chair = _seated_start(model, states, scene, props.seated_frames, props.stand_up_frames)
    if props.excursion is not None:
        states[:, 0] += props.excursion.offsets(len(states))  # camera x is the floor's sideways axis
    return states, chair


def _seated_start(model: BodyModel, states: np.ndarray, scene: Scene, seated: int,
                  stand_up: int) -> tuple[np.ndarray, Box]:  # fmt: skip
    """Sit the subject for `seated` frames a little behind where the motion starts, then blend
    into the motion over `stand_up` frames (rising and stepping forward), feet on the floor; a
    chair is placed under the seated thighs."""
    n = min(seated + stand_up, len(states))
    rot, centre = scene.world_to_camera()
    up = rot @ np.array([0.0, 1.0, 0.0])  # world up in camera coordinates
    hip_l, hip_r = JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")
    left = model.joints(states[:1])[0, hip_l] - model.joints(states[:1])[0, hip_r]
    forward = np.cross(left, up)  # body x (left) cross y (up) is z (forward)
    forward /= np.linalg.norm(forward)
    sit = states[:n].copy()
    for side in ("l", "r"):
        sit[:, dof_index(f"{side}_hip.rx")] = SEATED_HIP_FLEX_RAD
        sit[:, dof_index(f"{side}_hip.ry")] = 0.0
        sit[:, dof_index(f"{side}_hip.rz")] = 0.0
        sit[:, dof_index(f"{side}_knee.flex")] = SEATED_KNEE_FLEX_RAD
        sit[:, dof_index(f"{side}_ankle.flex")] = 0.0
    sit[:, 4:6] = 0.0  # root pitch and roll: upright on the chair
    sit[:, :3] -= SEAT_BEHIND_M * forward
    weight = np.clip((np.arange(n) - seated + 1) / max(stand_up, 1), 0.0, 1.0)
    weight = weight * weight * (3 - 2 * weight)  # smooth start and end of standing up
    blended = sit + weight[:, None] * (states[:n] - sit)
    blended[:, 3] = states[:n, 3]  # the motion's heading (blending could wrap around)

    def lowest(s: np.ndarray) -> np.ndarray:
        return (skin_vertices(model.tracking_mesh, model.skin_matrices(s)) @ up).min(axis=1)

    blended[:, :3] -= (lowest(blended) - lowest(states[:n]))[:, None] * up  # feet back on the floor
    out = states.copy()
    out[:n] = blended
    hips = model.joints(blended[:1])[0, [hip_l, hip_r]].mean(axis=0)
    under_thighs = (hips + SEAT_AHEAD_OF_HIPS_M * forward) @ rot + centre  # world frame
    hip_height = float(hips @ rot[:, 1] + centre[1])
    chair = Box(lateral_m=-float(under_thighs[0]), distance_m=float(under_thighs[2]), width_m=0.5,
                height_m=hip_height - SEAT_BELOW_HIP_M, depth_m=0.5)  # fmt: skip
    return out, chair


@dataclass(frozen=True)
class ClipSpec:
    """One recording to generate: which clip, which stretch of it, where, and who."""

    clip: str
    start_s: float
    duration_s: float
    scene: Scene = field(default_factory=Scene)
    seed: int = 0
    amplitude: bool = True  # also write the amplitude image (bundled files skip it for size)


def generate(
    spec: ClipSpec,
    motion_dir: Path,
    out_path: Path,
    sensor: SensorModel | None = None,
    backend: str = "gl",
    props: Props | None = None,
) -> dict:
    """Render one recording file per the contract; returns its meta dictionary.

    `props` adds a hard scene's objects and path changes (see Props); without it the output
    is exactly what it always was, byte for byte, which the bundled recordings rely on.
    """
    sensor = sensor or SensorModel()
    scene = spec.scene
    motion = load_motion(motion_dir / spec.clip, fps=sensor.fps)
    first = int(round(spec.start_s * sensor.fps))
    n = int(round(spec.duration_s * sensor.fps))
    if first + n > motion.n_frames:
        raise ValueError(
            f"{spec.clip} has {motion.duration:.1f} s; asked for {spec.start_s + spec.duration_s:.1f} s"
        )
    landmarks = place_motion(motion.names, motion.positions[first : first + n], scene)
    model = BodyModel(scene.subject_shape)
    root_scale = _leg_length(model) / _motion_leg_length(motion)
    states = retarget(model, list(motion.names), landmarks, root_scale)
    states = _stand_on_floor(model, states, scene)
    source = {
        "source": f"synthetic from {spec.clip} (CMU mocap)",
        "clip": spec.clip,
        "clip_start_s": spec.start_s,
    }
    return render_recording(model, states, scene, sensor, out_path, spec.seed, source,
                            amplitude=spec.amplitude, backend=backend, props=props)  # fmt: skip


def render_recording(
    model: BodyModel,
    states: np.ndarray,
    scene: Scene,
    sensor: SensorModel,
    out_path: Path,
    seed: int,
    source: dict,
    amplitude: bool = True,
    backend: str = "gl",
    props: Props | None = None,
) -> dict:
    """Render the subject in `states` (N x D, standing on the floor) into a recording file.

    `source` holds meta's "source" and any fields that say where the motion came from. With
    `props`, meta also records them and `body_pixels`, the subject's visible pixels per frame,
    and frames where none is visible get NaN ground truth (nothing there to track).
    """
    rng = np.random.default_rng(seed)
    n = len(states)
    chair = None
    if props is not None:
        states, chair = _apply_path(model, states, scene, props)
    intr = sensor.intrinsics()
    s = sensor.supersample
    hi = Intrinsics(intr[0] * s, intr[1] * s, intr[2] * s + (s - 1) / 2, intr[3] * s + (s - 1) / 2,
                    sensor.width * s, sensor.height * s)
    background = plane_depths(scene, hi)
    renderer = make_renderer(hi, ErrorModel(), backend=backend, batch=16)
    if props is not None:
        background = _nearest(background, box_depths(props.boxes + ((chair,) if chair else ()), scene, hi))
        if props.bystander is not None:
            background = _nearest(background, _bystander_depth(props.bystander, scene, renderer))
    renderer.set_mesh(model.display_mesh)
    depth = np.empty((n, sensor.height, sensor.width), np.uint16)
    amplitude_images = np.empty_like(depth)
    body_pixels = np.zeros(n, np.int64)
    skin = model.skin_matrices(states)
    for start in range(0, n, 16):
        body = renderer.render_depth(skin[start : start + 16])
        for k, z_body in enumerate(body):
            seen = (z_body > 0) & ((z_body < background) | (background == 0))
            clean = np.where(seen, z_body, background)
            depth[start + k], amplitude_images[start + k] = measure(clean, hi, sensor, rng)
            body_pixels[start + k] = round(int(seen.sum()) / (s * s))
    renderer.close()
    meta = {
        "sensor": "SR4000 (simulated)",
        "fps": sensor.fps,
        **source,
        "seed": seed,
        "scene": {k: v for k, v in asdict(scene).items() if k != "subject_shape"},
        "body_shape": json.loads(scene.subject_shape.to_json()),
        "sensor_model": asdict(sensor),
    }
    gt = model.joints(states).astype(np.float32)
    if props is not None:
        meta["props"] = asdict(props)
        meta["body_pixels"] = body_pixels.tolist()
        gt[body_pixels == 0] = np.nan
    save_recording(
        out_path,
        depth=depth,
        intrinsics=intr,
        timestamps=np.arange(n) / sensor.fps,
        meta=meta,
        amplitude=amplitude_images if amplitude else None,
        gt_joints=gt,
        gt_joint_names=np.array(JOINT_NAMES),
    )
    return meta


def _leg_length(model: BodyModel) -> float:
    return model.shape.thigh + model.shape.shin


def _motion_leg_length(motion) -> float:
    names = list(motion.names)
    rest = motion.rest_positions
    hip, knee, ankle = (rest[names.index(f"l_{j}")] for j in ("hip", "knee", "ankle"))
    return float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))


def _stand_on_floor(model: BodyModel, states: np.ndarray, scene: Scene) -> np.ndarray:
    """Shift the root vertically so the soles touch the floor in most frames."""
    rot, centre = scene.world_to_camera()
    verts = skin_vertices(model.tracking_mesh, model.skin_matrices(states))
    heights = (verts @ rot)[..., 1] + centre[1]  # world y of every vertex
    lowest = heights.min(axis=1)
    ground = float(np.percentile(lowest, 10))
    shifted = states.copy()
    shifted[:, :3] -= rot @ np.array([0.0, ground, 0.0])
    return shifted


# The recordings that ship in recordings/: `python -m tracker generate --bundled` remakes them.
BUNDLED: dict[str, ClipSpec] = {
    "walk": ClipSpec(
        "max_131_02.bvh", start_s=2.5, duration_s=5.2, amplitude=False, seed=1,
        scene=Scene(subject_distance_m=3.6, wall_distance_m=4.9, camera_height_m=0.95, camera_tilt_deg=0.0),
    ),
    "jumps": ClipSpec(
        "daz_14_07_jump_reach_first1468.bvh", start_s=0.5, duration_s=5.2, amplitude=False, seed=2,
        scene=Scene(
            subject_distance_m=3.6, wall_distance_m=4.7, heading_deg=15.0, camera_tilt_deg=0.0,
            subject_shape=BodyShape.for_height(1.68),
        ),
    ),
    "reach": ClipSpec(
        "daz_14_08_first1500.bvh", start_s=1.0, duration_s=5.2, amplitude=False, seed=3,
        # A large room: the back wall is beyond the sensor's range and returns nothing.
        scene=Scene(
            subject_distance_m=3.4, wall_distance_m=7.0, heading_deg=-10.0, camera_tilt_deg=0.0,
            camera_height_m=1.1, subject_shape=BodyShape.for_height(1.82).with_limbs(arm_factor=1.04),
        ),
    ),
}
