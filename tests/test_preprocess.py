"""Preprocessing on ray-cast synthetic scenes: a tilted camera, a floor, a back wall, a "person"."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from tracker.io.recording import Frame, Intrinsics
from tracker.observe.preprocess import (
    BACKGROUND,
    FLOOR,
    INVALID,
    SUBJECT,
    UNMEASURED_SURFACE_M,
    BackgroundModel,
    PreprocessParams,
    _segment,
    hiding_surfaces,
    preprocess,
)

# SR4000-like: 176x144 pixels, 43.6 x 34.6 degree field of view.
K = Intrinsics.from_fov(176, 144, 43.6, 34.6)
PARAMS = PreprocessParams()

# World frame: X right, Y down (gravity), Z forward and horizontal; the camera sits at the origin.
# A part is ("box", lo, hi) axis-aligned, or ("cylinder", x, z, radius, y_top, y_bottom) upright.


@dataclass(frozen=True)
class Scene:
    depth: np.ndarray  # (H, W) float32 metres, 0 where no surface within reach
    hit: np.ndarray  # (H, W) int: -2 nothing, -1 floor, 0 wall, i > 0 part i - 1
    floor_plane: np.ndarray  # (4,) the true floor in camera coordinates, normal up
    person: np.ndarray  # (H, W) bool, pixels whose first hit is a person part

    def frame(self, index: int = 0) -> Frame:
        return Frame(index=index, depth=self.depth, intrinsics=K, time=index / 30)


def person(x: float = 0.0, z: float = 2.5, cam_height: float = 1.0, scale: float = 1.0) -> list:
    """Legs, torso and arms standing on the floor, facing the camera; 1.45 m to the shoulders."""
    floor = cam_height

    def up(h: float) -> float:  # world Y of a point h metres above the floor
        return floor - h * scale

    legs = [("cylinder", x + dx * scale, z, 0.07 * scale, up(0.85), up(0.0)) for dx in (-0.1, 0.1)]
    arms = [
        ("cylinder", x + dx * scale, z, 0.05 * scale, up(1.45), up(0.75)) for dx in (-0.25, 0.25)
    ]
    torso = (
        "box",
        (x - 0.2 * scale, up(1.45), z - 0.1 * scale),
        (x + 0.2 * scale, up(0.85), z + 0.1 * scale),
    )
    return [*legs, torso, *arms]


def camera_axes(pitch_down_deg: float, roll_deg: float) -> np.ndarray:
    """3x3 matrix whose columns are the camera's x, y, z axes in world coordinates."""
    p, r = math.radians(pitch_down_deg), math.radians(roll_deg)
    x = np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, math.cos(p), -math.sin(p)])
    z = np.array([0.0, math.sin(p), math.cos(p)])
    return np.column_stack(
        [math.cos(r) * x + math.sin(r) * y, -math.sin(r) * x + math.cos(r) * y, z]
    )


def render(
    parts: list,
    pitch_down_deg: float = 10.0,
    roll_deg: float = 0.0,
    cam_height: float = 1.0,
    wall_z: float | None = 5.0,
    noise: float = 0.0,
    seed: int = 0,
) -> Scene:
    """Ray-cast the floor, the wall and the parts; noise is a fraction of depth (ToF-like)."""
    axes = camera_axes(pitch_down_deg, roll_deg)
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    rays_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], axis=-1)
    rays = rays_cam @ axes.T  # a point at ray parameter t has camera depth z = t
    rx, ry, rz = rays[..., 0], rays[..., 1], rays[..., 2]
    best = np.full(u.shape, np.inf)
    hit = np.full(u.shape, -2)

    def offer(t: np.ndarray, code: int) -> None:
        closer = np.isfinite(t) & (t > 0) & (t < best)
        best[closer] = t[closer]
        hit[closer] = code

    with np.errstate(divide="ignore", invalid="ignore"):
        offer(cam_height / ry, -1)
        if wall_z is not None:
            offer(wall_z / rz, 0)
        for i, part in enumerate(parts, start=1):
            if part[0] == "box":
                lo, hi = np.asarray(part[1]), np.asarray(part[2])
                t1, t2 = lo / rays, hi / rays
                t_in = np.minimum(t1, t2).max(axis=-1)
                t_out = np.maximum(t1, t2).min(axis=-1)
                offer(np.where(t_out >= t_in, t_in, np.nan), i)
            else:
                _, cx, cz, radius, y_top, y_bottom = part
                a = rx * rx + rz * rz
                b = -2 * (rx * cx + rz * cz)
                c = cx * cx + cz * cz - radius * radius
                t = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
                y = ry * t
                offer(np.where((y >= y_top) & (y <= y_bottom), t, np.nan), i)
    depth = np.where(np.isfinite(best), best, 0.0)
    if noise:
        depth = depth * (1 + noise * np.random.default_rng(seed).standard_normal(depth.shape))
    normal_world = np.array([0.0, -1.0, 0.0])  # up
    floor_plane = np.append(axes.T @ normal_world, cam_height)
    return Scene(depth.astype(np.float32), hit, floor_plane, hit > 0)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_intrinsics_from_fov_match_the_sensor() -> None:
    assert K.fx == pytest.approx(220, rel=0.01)
    assert K.fy == pytest.approx(231, rel=0.01)


@pytest.mark.parametrize(
    ("pitch", "roll", "height", "noise"),
    [(10, 0, 1.0, 0.0), (10, 0, 1.0, 0.004), (25, 5, 1.6, 0.004), (30, -8, 0.8, 0.004)],
)
def test_floor_plane_is_recovered(pitch: float, roll: float, height: float, noise: float) -> None:
    scene = render(person(cam_height=height), pitch, roll, height, noise=noise)
    result = preprocess(scene.frame(), PARAMS)
    assert result.floor_plane is not None
    assert angle_deg(result.floor_plane[:3], scene.floor_plane[:3]) < 2.0
    assert result.floor_plane[3] == pytest.approx(height, abs=0.02)
    floor_pixels = scene.hit == -1
    assert (result.labels[floor_pixels & result.valid] == FLOOR).mean() > 0.8


@pytest.mark.parametrize(
    ("distance", "noise"), [(2.5, 0.0), (2.5, 0.004), (1.6, 0.004), (4.0, 0.004)]
)
def test_subject_mask_matches_the_person(distance: float, noise: float) -> None:
    # At 1.6 m the person covers more pixels than the wall behind it: still not background.
    scene = render(person(z=distance), noise=noise)
    result = preprocess(scene.frame(), PARAMS)
    assert iou(result.subject_mask, scene.person) > 0.9
    assert result.subject_mask.dtype == bool and result.labels.dtype == np.uint8
    assert np.array_equal(result.labels == SUBJECT, result.subject_mask)
    assert np.all(result.subject_depth[~result.subject_mask] == 0)
    assert np.allclose(result.subject_depth[result.subject_mask], scene.depth[result.subject_mask])
    assert result.points.shape == (result.subject_mask.sum(), 3)
    assert result.points.dtype == np.float32
    # The points are where the person stands (its front 0.1 m before its centre).
    assert np.median(result.points[:, 2]) == pytest.approx(distance - 0.05, abs=0.1)
    assert result.labels[scene.hit == 0].max() <= BACKGROUND  # the wall is never subject


def test_arm_in_front_of_the_torso_stays_with_the_subject() -> None:
    forearm = ("box", (-0.15, 1.0 - 1.15, 2.15), (0.15, 1.0 - 1.05, 2.25))  # 0.2 m before it
    parts = [*person(), forearm]
    scene = render(parts)
    result = preprocess(scene.frame(), PARAMS)
    forearm_pixels = scene.hit == len(parts)
    assert forearm_pixels.sum() > 100
    assert result.subject_mask[forearm_pixels].mean() > 0.95
    assert iou(result.subject_mask, scene.person) > 0.9


def test_scene_without_a_person_has_an_empty_subject() -> None:
    scene = render([], noise=0.004)
    result = preprocess(scene.frame(), PARAMS)
    assert not result.subject_mask.any()
    assert result.points.shape == (0, 3)
    assert result.centroid is None
    assert result.floor_plane is not None and len(result.background_planes) >= 1


def test_all_invalid_frame_gives_empty_result() -> None:
    frame = Frame(index=0, depth=np.zeros((K.height, K.width), np.float32), intrinsics=K, time=0)
    result = preprocess(frame, PARAMS)
    assert not result.valid.any() and not result.subject_mask.any()
    assert result.floor_plane is None
    assert np.all(result.labels == INVALID)


def test_nan_inf_and_out_of_range_depths_are_invalid() -> None:
    scene = render(person(), noise=0.004)
    depth = scene.depth.copy()
    rng = np.random.default_rng(1)
    spoiled = rng.random(depth.shape) < 0.05
    depth[spoiled] = rng.choice([np.nan, np.inf, -np.inf, -1.0, 0.1, 9.0], spoiled.sum())
    frame = Frame(index=0, depth=depth, intrinsics=K, time=0)
    with np.errstate(all="raise"):  # no NaN arithmetic anywhere downstream
        result = preprocess(frame, PARAMS)
    assert not result.valid[spoiled].any()
    assert np.all(result.labels[spoiled] == INVALID)
    assert np.all(np.isfinite(result.points))
    assert iou(result.subject_mask, scene.person & ~spoiled) > 0.9


def test_flying_pixels_on_the_silhouette_are_removed() -> None:
    scene = render(person(), wall_z=3.5)
    depth = scene.depth.copy()
    # A mixed pixel half-way between the person's edge and the wall, right of the silhouette.
    row = 60
    edge = int(np.flatnonzero(scene.person[row])[-1]) + 1
    depth[row, edge] = (depth[row, edge - 1] + depth[row, edge + 1]) / 2
    result = preprocess(Frame(0, depth, K, 0.0), PARAMS)
    assert not result.valid[row, edge]
    assert result.valid[row, edge - 1] and result.valid[row, edge + 1]


def test_previous_frame_is_reused_and_keeps_the_result() -> None:
    first = render(person(), noise=0.004, seed=1)
    second = render(person(x=0.03), noise=0.004, seed=2)  # the person moved 3 cm
    a = preprocess(first.frame(0), PARAMS)
    b = preprocess(second.frame(1), PARAMS, previous=a)
    assert b.floor_plane is not None and a.floor_plane is not None
    assert angle_deg(b.floor_plane[:3], second.floor_plane[:3]) < 2.0
    assert iou(b.subject_mask, second.person) > 0.9


def test_previous_subject_is_preferred_over_a_larger_one() -> None:
    big, small = person(x=-0.8, z=2.6), person(x=0.9, z=3.2, scale=0.8)
    scene = render([*big, *small])
    big_mask = (scene.hit >= 1) & (scene.hit <= len(big))
    small_mask = scene.hit > len(big)
    alone = preprocess(scene.frame(), PARAMS)
    assert iou(alone.subject_mask, big_mask) > 0.9
    # Seed the "previous" frame with the small person only.
    small_only = preprocess(render(small).frame(), PARAMS)
    tracked = preprocess(scene.frame(1), PARAMS, previous=small_only)
    assert iou(tracked.subject_mask, small_mask) > 0.9


def test_background_model_removes_clutter_no_plane_explains() -> None:
    clutter = [("box", (-1.4, 0.4, 3.0), (-0.9, 1.0, 3.3))]  # a 0.6 m high crate at the side
    empty = render(clutter, wall_z=None)
    model = BackgroundModel.from_depths([empty.depth, empty.depth])
    # Person-sized clutter alone looks like a subject; the model knows better.
    assert preprocess(empty.frame(), PARAMS).subject_mask[empty.hit == 1].mean() > 0.9
    assert not preprocess(empty.frame(), PARAMS, background=model).subject_mask.any()
    scene = render([*person(), *clutter], wall_z=None)
    result = preprocess(scene.frame(), PARAMS, background=model)
    person_pixels = scene.person & (scene.hit <= len(person()))
    assert iou(result.subject_mask, person_pixels) > 0.9
    # With the subject passing through, the per-pixel maximum still finds the background.
    moving = BackgroundModel.from_depths([scene.depth, empty.depth], statistic="max")
    seen = person_pixels & (empty.depth > 0)
    assert seen.sum() > 1000
    assert np.allclose(moving.depth[seen], empty.depth[seen])


def test_timings_cover_every_stage() -> None:
    result = preprocess(render(person()).frame(), PARAMS)
    assert set(result.timings) == {"valid", "floor", "background", "segment", "total"}
    assert all(t >= 0 for t in result.timings.values())


def test_wrong_sized_frame_is_refused() -> None:
    frame = Frame(0, np.zeros((10, 10), np.float32), K, 0.0)
    with pytest.raises(ValueError, match="intrinsics"):
        preprocess(frame, PARAMS)


def test_inconsistent_params_are_refused() -> None:
    with pytest.raises(ValueError, match="min_range_m"):
        PreprocessParams(min_range_m=6.0)


def test_hiding_surfaces_mark_floor_occluders_and_unmeasured_edges() -> None:
    """Floor pixels carry minus their depth, other surfaces their depth, the subject nothing,
    unmeasured pixels next to the subject a tiny depth and unmeasured ones far from it none."""
    box = ("box", (0.3, 0.4, 1.8), (0.8, 1.0, 2.0))  # a low box in front, beside the person
    scene = render([*person(z=2.5), box])
    depth = scene.depth.copy()
    result = preprocess(scene.frame(), PARAMS)
    edge = np.argwhere(result.subject_mask)[0]  # a dropout on the subject's top row
    far = (5, 5)
    depth[tuple(edge)] = 0.0
    depth[far] = 0.0
    result = preprocess(Frame(index=0, depth=depth, intrinsics=K, time=0.0), PARAMS)
    hide = hiding_surfaces(depth, result, edge_px=3)
    assert np.all(hide[result.subject_mask] == 0)
    floor = result.labels == FLOOR
    assert floor.sum() > 100
    np.testing.assert_allclose(hide[floor], -depth[floor])
    on_box = (scene.hit == 6) & result.valid & ~result.subject_mask & ~floor
    assert on_box.sum() > 20
    np.testing.assert_allclose(hide[on_box], depth[on_box])
    assert hide[tuple(edge)] == UNMEASURED_SURFACE_M
    assert hide[far] == 0.0
    assert np.all(hiding_surfaces(depth, result, edge_px=0)[~result.valid] == 0)


def test_a_larger_box_beside_the_person_is_not_taken_for_the_subject() -> None:
    """Segmentation alone, on a flat person shape and a solid box with more frontal area, both
    standing on the floor 3 m away: how much of its upright rectangle a component fills keeps the
    person; without that the box would win."""
    z = np.zeros((K.height, K.width), np.float32)
    person_px = np.zeros(z.shape, bool)
    person_px[20:32, 50:60] = True  # head
    person_px[32:80, 40:70] = True  # torso
    person_px[32:75, 34:39] = person_px[32:75, 71:76] = True  # arms
    person_px[80:128, 42:53] = person_px[80:128, 57:68] = True  # legs
    box_px = np.zeros(z.shape, bool)
    box_px[60:128, 100:165] = True
    z[person_px | box_px] = 3.0
    ray_x, ray_y = K.pixel_rays()
    cloud = np.stack([z * ray_x, z * ray_y[:, None], z])
    height = 1.0 - cloud[1]  # camera 1 m above a level floor
    up = np.array([0.0, -1.0, 0.0])
    assert box_px.sum() > person_px.sum()
    solid = _segment(cloud, height, z > 0, K, PreprocessParams(subject_max_fill=2.0), None, up, True, ())
    assert np.array_equal(solid, box_px)
    assert np.array_equal(_segment(cloud, height, z > 0, K, PARAMS, None, up, True, ()), person_px)


def flat_person() -> np.ndarray:
    """A person's pixels (H, W) bool standing 3 m away: head, torso, arms down, legs."""
    px = np.zeros((K.height, K.width), bool)
    px[20:32, 50:60] = True
    px[32:80, 40:70] = True
    px[32:75, 34:39] = px[32:75, 71:76] = True
    px[80:128, 42:53] = px[80:128, 57:68] = True
    return px


def shattered(z: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Bring every other column of `where` 0.12 m nearer (in place), past the component jump, as
    noise at grazing angles does to a thin limb: each of those columns becomes a component of its
    own, 2 px from the next, and the columns between are cut as the far side of a jump. Returns
    the near columns' pixels."""
    near = where & (np.arange(z.shape[1]) % 2 == 1)[None]
    z[near] -= 0.12
    return near


def person_and(rows: slice, cols: slice, depth: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (H, W) of `flat_person` at 3 m and of one more rectangle at `depth`, broken into
    pieces by `shattered` -> (depth, the person's pixels, the pieces' pixels)."""
    z = np.zeros((K.height, K.width), np.float32)
    body = flat_person()
    extra = np.zeros(z.shape, bool)
    extra[rows, cols] = True
    z[body] = 3.0
    z[extra] = depth
    return z, body, shattered(z, extra)


def segment_flat(z: np.ndarray, on_floor: np.ndarray | None = None,
                 walls: tuple[np.ndarray, ...] = ()) -> np.ndarray:
    """`_segment` with the camera 1 m above a level floor; `on_floor` pixels 5 cm above it."""
    ray_x, ray_y = K.pixel_rays()
    cloud = np.stack([z * ray_x, z * ray_y[:, None], z])
    height = 1.0 - cloud[1] if on_floor is None else np.where(on_floor, 0.05, 1.0 - cloud[1])
    return _segment(cloud, height, z > 0, K, PARAMS, None, np.array([0.0, -1.0, 0.0]), True, walls)


def test_a_thin_limb_broken_into_pixels_by_noise_stays_with_the_subject() -> None:
    """An arm held out 44 px long in pieces 2 px apart: they join ring by ring (2 px a ring), all
    of them, not only those of the first few rings next to the body."""
    z, body, pieces = person_and(slice(33, 36), slice(76, 120))  # the arm
    subject = segment_flat(z)
    assert np.array_equal(subject & body, body)
    assert subject[pieces].all()


def test_noise_on_the_floor_does_not_chain_onto_the_subject() -> None:
    """The same pieces lying on the floor beside a foot (5 cm above it, too high for the
    floor fit): past the first rings they stay out, or floor noise would creep along the floor."""
    rows, cols = slice(126, 128), slice(68, 110)
    z, body, pieces = person_and(rows, cols)
    strip = np.zeros(z.shape, bool)
    strip[rows, cols] = True
    subject = segment_flat(z, on_floor=strip)
    assert np.array_equal(subject & body, body)
    assert subject[:, :72][pieces[:, :72]].all()  # the first rings take any piece
    assert not subject[:, 80:][pieces[:, 80:]].any()


def test_a_far_limb_behind_the_body_joins_but_a_box_or_wall_noise_there_does_not() -> None:
    """Seen from the side, the far leg is 0.3-0.5 m behind the near one. A component that far
    behind joins when it is limb-sized (25 px up to a quarter of the body) and clear of the floor;
    a box as far behind, or a wall's scattered noise pixels, do not."""
    z = np.zeros((K.height, K.width), np.float32)
    body = flat_person()
    z[body] = 3.0
    far_leg = np.zeros(z.shape, bool)
    far_leg[82:128, 68:74] = True  # beside the near leg
    box = np.zeros(z.shape, bool)
    box[40:60, 77:137] = True  # beside the right arm: 39% of the body, too low to be a subject
    noise = np.zeros(z.shape, bool)
    noise[40:70:3, 11:33:3] = True  # one pixel each, the nearest 2 px from the left arm
    z[far_leg | box | noise] = 3.4
    assert far_leg.sum() < 0.25 * body.sum() < box.sum()
    subject = segment_flat(z)
    assert np.array_equal(subject & body, body)
    assert subject[far_leg].all()
    assert not subject[box].any() and not subject[noise].any()


def test_noise_just_off_a_wall_does_not_chain_onto_the_subject() -> None:
    """A person 0.3 m before a wall: the wall's noise pixels just off its plane, in pieces 2 px
    apart beside the person, join only in the first rings; past them, what lies within 15 cm of a
    background plane stays out, or each piece would join the last across the whole wall."""
    z, body, pieces = person_and(slice(40, 60), slice(76, 130), 3.32)  # pieces 0.1 m off the plane
    z[(z > 3.3)] = 0.0  # the rest of the wall is on its plane: background already
    wall = np.array([0.0, 0.0, -1.0, 3.3])  # z = 3.3, facing the camera
    subject = segment_flat(z, walls=(wall,))
    assert np.array_equal(subject & body, body)
    assert subject[:, :80][pieces[:, :80]].all()  # the first rings take any piece
    assert not subject[:, 90:][pieces[:, 90:]].any()
