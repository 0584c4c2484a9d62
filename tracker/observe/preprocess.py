"""Per-frame preprocessing: valid pixels, floor and background removal, subject segmentation.

The tracker compares rendered bodies with the subject's pixels only, so everything else in the
depth image (floor, walls, clutter, sensor junk) is labelled here, once per frame:

    0 INVALID     no usable depth (no return, NaN/inf, out of range, flying pixel)
    1 BACKGROUND  valid but not the subject (walls, clutter, other components)
    2 FLOOR       on or below the fitted floor plane
    3 SUBJECT     the chosen person component

Planes are (4,) float64 (n, d) with |n| = 1 and n . p + d = 0, oriented so the camera lies on
the positive side (d > 0): a floor normal points up, a wall normal points at the camera.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from tracker.io.recording import Frame, Intrinsics

INVALID, BACKGROUND, FLOOR, SUBJECT = 0, 1, 2, 3

_NEIGHBOURS_8 = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
_MERGE_WINDOW = (5, 5)  # neighbours up to 2 px away: across one cut pixel
_MERGE_ROUNDS = 3  # an occluder in front of an occluder (hand on forearm on torso)
# A thin limb seen at grazing angles is noisy enough to break into one-pixel components, which
# join one ring of 2 px per round: a forearm held out needs a round per 2 px of its length.
# Those later rounds take only components clear of the floor and of the background planes: the
# noise just off a plane chains along it, each piece joining the last.
_LIMB_ROUNDS = 48
_CLEAR_M = 0.15
# Seen from the side, the far leg or arm is 0.3-0.5 m behind the body where they meet. A component
# that far behind joins if it is limb-sized and clear of the floor and the walls: a wall that
# near has only scattered noise pixels off its plane, and a box is larger than a limb.
_LIMB_BEHIND_M = 0.5
_LIMB_MIN_PX = 25
_LIMB_MAX_SHARE = 0.25  # of the subject's first component
MAX_RANSAC = 4096  # most RANSAC points and iterations: a (points x planes) float array stays < 150 MB


@dataclass(frozen=True)
class PreprocessParams:
    """Preprocessing settings; lengths in metres, angles in degrees, sizes in pixels.

    Attributes:
        min_range_m, max_range_m: depths outside [min, max] are invalid (0.3-5 m suits ToF).
        remove_flying_pixels: drop pixels that jump away from both neighbours along a row or
            a column (ToF mixed pixels on silhouettes, isolated speckle).
        flying_pixel_jump: that jump as a fraction of the pixel's depth; relative so that a
            far, steeply slanted floor (about 2-3 % per pixel at 5 m) is not flagged.
        ransac_sample: points drawn per RANSAC fit and its least-squares refinement; a few
            hundred fix a plane to well under a degree and are cheap to score.
        floor_ransac_iterations: random plane hypotheses per floor fit; a quarter of them when
            the previous frame's plane is offered as well.
        floor_inlier_m: distance to the floor plane that counts as floor (fit and removal).
        floor_up: prior "up" direction in camera coordinates ((0, -1, 0): y points down).
        floor_max_tilt_deg: largest angle between the floor normal and floor_up (camera pitch
            or roll); the default admits cameras tilted by up to about 30 degrees.
        floor_search_fraction: the lower part of the image (by rows) where floor is sampled.
        floor_min_inlier_fraction: a floor must explain this share of the sampled points,
            otherwise there is none in view.
        floor_below_m, floor_max_below_fraction: a floor has almost nothing under it: a plane
            with more than this share of the sampled points further than floor_below_m below
            it is no floor (a plane through a person whose background was removed, or through
            the near floor and the foot of a wall, has a third of them).
        background_planes: how many large planes facing the camera (back wall, side wall) to
            remove together with everything behind them; the largest (in m2) goes first;
            0 disables.
        background_ransac_iterations: random hypotheses per background-plane fit; a quarter
            of them when the previous frame's planes are offered as well.
        background_inlier_m: distance to a background plane that counts as on it.
        background_max_angle_deg: largest angle between a background plane's normal and the
            direction back at the camera (0, 0, -1).
        background_min_area_m2: frontal area (metres squared, as seen by the camera) a plane
            must cover to be background; a person's torso is well below 1 m2, a wall above.
        background_margin_m: with a BackgroundModel, pixels not at least this much in front of
            the model's depth are background.
        component_jump_m: depth step between 8-neighbours that separates surfaces.
        min_component_px: smaller components are never chosen as the subject.
        subject_min_height_m, subject_max_height_m: the visible height (along the floor
            normal) a subject component must have.
        merge_behind_m: an adjacent component no more than this behind the subject where they
            meet joins it (a limb, the far leg), a limb-sized one clear of the floor up to 0.5 m
            (the far leg seen from the side); components in front of it (an arm across the
            torso) always join.
        track_radius_m: with a previous frame, a component's score falls to half this far from
            the previous subject's centroid.
        subject_max_fill: a component filling more than this share of its upright bounding
            rectangle (metres across by metres high) is solid like a box or a door, not a
            person with limbs and a head; its score falls, to a tenth at 0.25 more (the
            rectangle spans the 1st to 99th percentiles, so a box fills a little over 1).
        seed: RANSAC random seed (mixed with the frame index), so runs are repeatable.
    """

    min_range_m: float = 0.3
    max_range_m: float = 5.0
    remove_flying_pixels: bool = True
    flying_pixel_jump: float = 0.05
    ransac_sample: int = 512
    floor_ransac_iterations: int = 64
    floor_inlier_m: float = 0.03
    floor_up: tuple[float, float, float] = (0.0, -1.0, 0.0)
    floor_max_tilt_deg: float = 35.0
    floor_search_fraction: float = 0.5
    floor_min_inlier_fraction: float = 0.1
    floor_below_m: float = 0.15
    floor_max_below_fraction: float = 0.05
    background_planes: int = 2
    background_ransac_iterations: int = 64
    background_inlier_m: float = 0.05
    background_max_angle_deg: float = 60.0
    background_min_area_m2: float = 1.0
    background_margin_m: float = 0.1
    component_jump_m: float = 0.1
    min_component_px: int = 50
    subject_min_height_m: float = 0.5
    subject_max_height_m: float = 2.3
    merge_behind_m: float = 0.3
    track_radius_m: float = 0.5
    subject_max_fill: float = 0.75
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ValueError("PreprocessParams needs 0 <= min_range_m < max_range_m.")
        # RANSAC scores every sampled point against every hypothesis at once, so both are capped:
        # ten million iterations, typed into the debugger, took all of the machine's memory.
        if not 3 <= self.ransac_sample <= MAX_RANSAC or not all(
            1 <= n <= MAX_RANSAC for n in (self.floor_ransac_iterations, self.background_ransac_iterations)
        ):
            raise ValueError(f"PreprocessParams needs 3 <= ransac_sample <= {MAX_RANSAC} and "
                             f"1 <= iterations <= {MAX_RANSAC}.")  # fmt: skip
        if self.seed < 0:
            raise ValueError("PreprocessParams needs seed >= 0.")
        if not math.hypot(*self.floor_up) > 0 or not self.track_radius_m > 0:
            raise ValueError("PreprocessParams needs a floor_up of non-zero length and track_radius_m > 0.")
        if not 0 < self.floor_search_fraction <= 1:
            raise ValueError("PreprocessParams needs 0 < floor_search_fraction <= 1.")
        if self.subject_min_height_m > self.subject_max_height_m:
            raise ValueError("PreprocessParams needs subject_min_height_m <= subject_max_height_m.")


@dataclass(frozen=True, eq=False)
class BackgroundModel:
    """Depth of the empty scene per pixel, (H, W) float32 metres, 0 where unknown.

    Removes clutter that no plane explains; build it from frames without the subject, or
    (statistic "max") from frames through which the subject moves, keeping the farthest return.
    """

    depth: np.ndarray

    @classmethod
    def from_depths(
        cls,
        depths: Sequence[np.ndarray] | np.ndarray,
        statistic: Literal["median", "max"] = "median",
    ) -> BackgroundModel:
        """Per-pixel median (or max) of valid returns over (N, H, W) depth images in metres."""
        stack = np.asarray(depths, dtype=np.float32)
        if stack.ndim != 3 or stack.shape[0] == 0:
            raise ValueError(f"BackgroundModel needs (N, H, W) depth images, got {stack.shape}.")
        stack = np.where(np.isfinite(stack) & (stack > 0), stack, np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels stay unknown
            reduced = np.nanmedian(stack, axis=0) if statistic == "median" else np.nanmax(stack, 0)
        return cls(np.nan_to_num(reduced, nan=0.0).astype(np.float32))

    def explains(self, depth_m: np.ndarray, margin_m: float) -> np.ndarray:
        """Pixels (bool (H, W)) not at least margin_m in front of the known background."""
        if depth_m.shape != self.depth.shape:
            raise ValueError(
                f"BackgroundModel is {self.depth.shape} but the frame is {depth_m.shape}; "
                "build the model from frames of the same camera."
            )
        return (self.depth > 0) & (depth_m > self.depth - margin_m)


@dataclass(frozen=True, eq=False)
class Preprocessed:
    """One frame's preprocessing result (see the module docstring for labels and planes).

    valid: (H, W) bool usable depth; labels: (H, W) uint8 codes; subject_mask: (H, W) bool;
    subject_depth: (H, W) float32 metres, 0 outside the subject; points: (N, 3) float32
    subject points, camera frame, metres; timings: seconds spent on "valid", "floor",
    "background", "segment" and in "total".
    """

    valid: np.ndarray
    floor_plane: np.ndarray | None
    background_planes: tuple[np.ndarray, ...]
    labels: np.ndarray
    subject_mask: np.ndarray
    subject_depth: np.ndarray
    points: np.ndarray
    timings: dict[str, float]

    @property
    def centroid(self) -> np.ndarray | None:
        """Mean subject point (3,), None when there is no subject."""
        return self.points.mean(axis=0) if len(self.points) else None


def preprocess(
    frame: Frame,
    params: PreprocessParams = PreprocessParams(),
    previous: Preprocessed | None = None,
    background: BackgroundModel | None = None,
) -> Preprocessed:
    """Label one frame's pixels and extract the subject's points.

    `previous` (the last frame's result) seeds the plane fits and prefers the component nearest
    its subject, which keeps the labelling stable and the RANSAC short. A frame without a person
    gives an empty subject.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    k = frame.intrinsics
    depth = np.asarray(frame.depth, dtype=np.float32)
    if depth.shape != (k.height, k.width):
        raise ValueError(
            f"frame depth is {depth.shape} but its intrinsics are {k.width}x{k.height}."
        )
    rng = np.random.default_rng([params.seed, frame.index])

    # 1. Valid pixels; invalid depth becomes 0 so that no NaN travels further. The points are
    # kept as three (H, W) planes, (3, H, W), so that per-pixel plane distances stay contiguous.
    valid = (depth >= params.min_range_m) & (depth <= params.max_range_m)  # False for NaN
    if params.remove_flying_pixels:
        valid &= ~_flying_pixels(np.where(valid, depth, 0), params.flying_pixel_jump)
    z = np.where(valid, depth, np.float32(0))
    ray_x, ray_y = k.pixel_rays()
    cloud = np.stack([z * ray_x, z * ray_y[:, None], z])
    labels = valid.astype(np.uint8)  # INVALID or BACKGROUND until decided otherwise
    t = _lap(timings, "valid", t_start)

    # 2. Floor: RANSAC on the lower image part, then everything on or below it.
    floor = _fit_floor(
        cloud, valid, params, rng, None if previous is None else previous.floor_plane
    )
    rest = valid.copy()
    if floor is None:
        height = -cloud[1]  # without a floor, "up" is the camera's up
    else:
        height = _plane_distance(cloud, floor)
        on_floor = valid & (height < params.floor_inlier_m)
        labels[on_floor] = FLOOR
        rest &= ~on_floor
    t = _lap(timings, "floor", t)

    # 3. Background: the static model, then large planes facing the camera and what is behind.
    if background is not None:
        rest &= ~background.explains(z, params.background_margin_m)
    planes = _remove_background_planes(
        cloud, rest, k, params, rng, () if previous is None else previous.background_planes
    )
    t = _lap(timings, "background", t)

    # 4. Segmentation into depth-continuous components; choose the subject.
    centroid = None if previous is None else previous.centroid
    up = up_from_floor(floor)
    subject = _segment(cloud, height, rest, k, params, centroid, up, floor is not None, planes)
    labels[subject] = SUBJECT
    index = np.flatnonzero(subject)
    points = np.ascontiguousarray(cloud.reshape(3, -1)[:, index].T)
    subject_depth = np.where(subject, z, np.float32(0))
    t = _lap(timings, "segment", t)
    timings["total"] = t - t_start
    return Preprocessed(
        valid=valid,
        floor_plane=floor,
        background_planes=planes,
        labels=labels,
        subject_mask=subject,
        subject_depth=subject_depth,
        points=points,
        timings=timings,
    )


def _lap(timings: dict[str, float], stage: str, since: float) -> float:
    now = time.perf_counter()
    timings[stage] = now - since
    return now


def up_from_floor(plane: np.ndarray | None) -> np.ndarray:
    """Unit "up" in camera coordinates: the floor plane's normal turned upward (towards the
    camera's -y side), or the camera's -y without a floor."""
    if plane is None:
        return np.array([0.0, -1.0, 0.0])
    n = np.asarray(plane[:3], dtype=np.float64)
    n = n / np.linalg.norm(n)
    return n if n[1] < 0 else -n


def _plane_distance(cloud: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distance (H, W) float32 of a (3, H, W) cloud to a plane, positive camera-side."""
    a, b, c, d = (float(v) for v in plane)
    return cloud[0] * a + cloud[1] * b + cloud[2] * c + d


def _flying_pixels(z: np.ndarray, jump: float) -> np.ndarray:
    """Pixels that step by more than jump * depth to both neighbours in a row or a column."""
    flying = np.zeros(z.shape, bool)
    step = jump * z
    mid = z[:, 1:-1]
    flying[:, 1:-1] |= (np.abs(mid - z[:, :-2]) > step[:, 1:-1]) & (
        np.abs(mid - z[:, 2:]) > step[:, 1:-1]
    )
    mid = z[1:-1]
    flying[1:-1] |= (np.abs(mid - z[:-2]) > step[1:-1]) & (np.abs(mid - z[2:]) > step[1:-1])
    return flying & (z > 0)


def _sample(cloud: np.ndarray, mask: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """Up to `size` random points (n, 3) float64 where mask (repeats are harmless for RANSAC)."""
    index = np.flatnonzero(mask)
    if len(index) > size:
        index = index[rng.integers(0, len(index), size)]
    return cloud.reshape(3, -1)[:, index].T.astype(np.float64)


def _ransac_plane(
    points: np.ndarray,
    prior: np.ndarray,
    max_angle_deg: float,
    inlier_m: float,
    iterations: int,
    rng: np.random.Generator,
    hypotheses: Sequence[np.ndarray],
    weights: np.ndarray | None = None,
    max_below: tuple[float, float] | None = None,
) -> tuple[np.ndarray | None, float]:
    """The plane with most inliers among random triples and `hypotheses`, and its score.

    The score is the inlier count, or the inliers' summed `weights`. Only planes with the camera
    on their positive side and a normal within max_angle_deg of `prior` compete, and with
    `max_below` = (metres, share) only those with at most that share of the points further than
    that below them; all hypotheses are scored at once as one (points x hypotheses) product.
    """
    if len(points) < 3:
        return None, 0
    a, b, c = points[rng.integers(0, len(points), (3, iterations))]
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-9
    normals = normals[keep] / length[keep, None]
    offsets = -np.einsum("ij,ij->i", normals, a[keep])
    flip = np.where(offsets < 0, -1.0, 1.0)
    planes = np.column_stack([normals * flip[:, None], offsets * flip])
    if hypotheses:
        planes = np.vstack([np.asarray(hypotheses, dtype=np.float64), planes])
    planes = planes[planes[:, :3] @ prior >= math.cos(math.radians(max_angle_deg))]
    if not len(planes):
        return None, 0
    distance = points @ planes[:, :3].T + planes[:, 3]
    inliers = np.abs(distance) < inlier_m
    scores = inliers.sum(axis=0) if weights is None else weights @ inliers
    if max_below is not None:
        below_m, share = max_below
        possible = (distance < -below_m).sum(axis=0) <= share * len(points)
        if not possible.any():
            return None, 0
        scores = np.where(possible, scores, -1)
    best = int(np.argmax(scores))
    return planes[best], float(scores[best])


def _refine_plane(
    points: np.ndarray, plane: np.ndarray, inlier_m: float, prior: np.ndarray, max_angle_deg: float
) -> np.ndarray:
    """Least-squares refit on the inliers of `plane`; RANSAC triples are noisy.

    The first refit takes points three times as far: a triple a few degrees off meets a noisy
    far wall in a strip only, and a strip fixes no tilt across it, so refitting on it alone keeps
    the tilt (and leaves the wall's far half in the subject). The next two narrow the band
    again. A few hundred sampled inliers fix a plane to well under a degree, so `points` is the
    RANSAC sample, not the whole image.
    """
    for band in (3 * inlier_m, inlier_m, inlier_m):
        inliers = points[np.abs(points @ plane[:3] + plane[3]) < band]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        spread = inliers - centre
        normal = np.linalg.eigh(spread.T @ spread)[1][:, 0]
        offset = -float(normal @ centre)
        if offset < 0:
            normal, offset = -normal, -offset
        if normal @ prior < math.cos(math.radians(max_angle_deg)):
            break
        plane = np.append(normal, offset)
    return plane


def _fit_floor(
    cloud: np.ndarray,
    valid: np.ndarray,
    params: PreprocessParams,
    rng: np.random.Generator,
    previous: np.ndarray | None,
) -> np.ndarray | None:
    """The floor plane, or None when no plane near the prior explains enough lower points."""
    up = np.asarray(params.floor_up, dtype=np.float64)
    up /= np.linalg.norm(up)
    lower = valid.copy()
    lower[: round(valid.shape[0] * (1 - params.floor_search_fraction))] = False
    sample = _sample(cloud, lower, params.ransac_sample, rng)
    hypotheses = [] if previous is None else [previous]
    iterations = params.floor_ransac_iterations // (4 if hypotheses else 1) or 1
    below = (params.floor_below_m, params.floor_max_below_fraction)
    plane, count = _ransac_plane(sample, up, params.floor_max_tilt_deg, params.floor_inlier_m,
                                 iterations, rng, hypotheses, max_below=below)  # fmt: skip
    if plane is None or count < max(3, params.floor_min_inlier_fraction * len(sample)):
        return None
    plane = _refine_plane(sample, plane, params.floor_inlier_m, up, params.floor_max_tilt_deg)
    # The refit may tilt it onto what it was not fitted to; judged again on the same points.
    under = np.count_nonzero(sample @ plane[:3] + plane[3] < -params.floor_below_m)
    return plane if under <= params.floor_max_below_fraction * len(sample) else None


def _remove_background_planes(
    cloud: np.ndarray,
    rest: np.ndarray,
    k: Intrinsics,
    params: PreprocessParams,
    rng: np.random.Generator,
    previous: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, ...]:
    """Clear (in place) from `rest` large planes facing the camera and all points behind them."""
    toward_camera = np.array([0.0, 0.0, -1.0])
    iterations = params.background_ransac_iterations // (4 if previous else 1) or 1
    found: list[np.ndarray] = []
    for _ in range(params.background_planes):
        sample = _sample(cloud, rest, params.ransac_sample, rng)
        plane, _area = _ransac_plane(  # the largest plane in m2, not in pixels: a near torso
            sample, toward_camera, params.background_max_angle_deg, params.background_inlier_m,
            iterations, rng, previous, weights=sample[:, 2] ** 2,
        )  # fmt: skip
        if plane is None:
            break
        plane = _refine_plane(
            sample, plane, params.background_inlier_m, toward_camera,
            params.background_max_angle_deg,
        )  # fmt: skip
        distance = _plane_distance(cloud, plane)
        on_plane = rest & (np.abs(distance) < params.background_inlier_m)
        z_on = cloud[2][on_plane]
        if float(z_on @ z_on) / (k.fx * k.fy) < params.background_min_area_m2:  # frontal m2
            break
        rest &= distance >= params.background_inlier_m
        found.append(plane)
    return tuple(found)


def _segment(
    cloud: np.ndarray,
    height: np.ndarray,
    mask: np.ndarray,
    k: Intrinsics,
    params: PreprocessParams,
    previous_centroid: np.ndarray | None,
    up: np.ndarray,
    has_floor: bool,
    walls: tuple[np.ndarray, ...],
) -> np.ndarray:
    """The subject's pixels among `mask`: the best plausible component and what belongs to it.

    `height` (H, W) is each point's height above the floor (`has_floor`; else along `up`), `up`
    the floor's normal (camera frame), `walls` the background planes found. Components are cut
    at depth jumps by dropping the far pixel of every jump, so no component spans one; the
    subject then takes in adjacent components in front of it or just behind it, and the cut
    pixels continuous with it.
    """
    z = cloud[2]
    lateral = np.cross(up, (0.0, 0.0, 1.0))
    lateral /= max(float(np.linalg.norm(lateral)), 1e-9)
    jump = params.component_jump_m
    cut = _far_side_of_jumps(z, mask, jump)
    count, components, stats, _ = cv2.connectedComponentsWithStats(
        (mask & ~cut).view(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    best, best_score = 0, 0.0
    for label in 1 + np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= params.min_component_px):
        x0, y0, w, h, _ = stats[label]
        box = np.s_[y0 : y0 + h, x0 : x0 + w]
        inside = components[box] == label
        low, high = np.quantile(height[box][inside], [0.01, 0.99])
        if not params.subject_min_height_m <= high - low <= params.subject_max_height_m:
            continue
        depths = z[box][inside]
        score = float(depths @ depths) / (k.fx * k.fy)  # frontal area, m2
        across = np.quantile(np.tensordot(lateral, cloud[(slice(None), *box)][:, inside], 1), [0.01, 0.99])
        fill = score / max((across[1] - across[0]) * (high - low), 1e-6)
        score *= float(np.clip(1.0 - 3.6 * (fill - params.subject_max_fill), 0.1, 1.0))
        if previous_centroid is not None:
            centre = cloud[(slice(None), *box)][:, inside].mean(axis=1)
            offset = np.linalg.norm(centre - previous_centroid) / params.track_radius_m
            score /= 1 + offset * offset
        if score > best_score:
            best, best_score = label, score
    subject = components == best if best else np.zeros(mask.shape, bool)
    if best:
        flat, sizes = components.ravel(), stats[:, cv2.CC_STAT_AREA]
        clear = (np.bincount(flat, height.ravel(), count) > _CLEAR_M * sizes
                 if has_floor else np.ones(count, bool))  # fmt: skip
        for wall in walls:
            clear &= np.bincount(flat, _plane_distance(cloud, wall).ravel(), count) > _CLEAR_M * sizes
        limb_like = clear & (sizes >= _LIMB_MIN_PX) & (sizes <= _LIMB_MAX_SHARE * sizes[best])
        _merge_neighbours(subject, components, count, z, params.merge_behind_m, clear, limb_like)
        _grow_continuous(subject, cut, z, jump)
    return subject


def _far_side_of_jumps(z: np.ndarray, mask: np.ndarray, jump: float) -> np.ndarray:
    """Pixels of `mask` with an 8-neighbour in `mask` nearer by more than `jump`."""
    cut = np.zeros(mask.shape, bool)
    height, width = mask.shape
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each neighbour pair once
        a = np.s_[0 : height - dy, max(0, -dx) : width - max(0, dx)]
        b = np.s_[dy:height, max(0, dx) : width - max(0, -dx)]
        both = mask[a] & mask[b]
        step = z[b] - z[a]
        cut[a] |= both & (step < -jump)
        cut[b] |= both & (step > jump)
    return cut


def _merge_neighbours(
    subject: np.ndarray, components: np.ndarray, count: int, z: np.ndarray, merge_behind_m: float,
    clear: np.ndarray, limb_like: np.ndarray,
) -> None:
    """Add (in place) components next to the subject that are in front of or just behind it.

    Where a component's pixels come within 2 px of the subject, their depth is compared with the
    subject's mean depth around them; a component joins if on average it is nearer, or farther by
    at most merge_behind_m (_LIMB_BEHIND_M for those `limb_like`, (count,)). All components are
    judged at once: sensor noise makes hundreds. After _MERGE_ROUNDS rings, only components
    `clear` (count,) of the floor and the walls keep joining.
    """
    flat_labels, flat_z = components.ravel(), z.ravel()
    for round_ in range(_MERGE_ROUNDS + _LIMB_ROUNDS):
        near_count = _window_sum(subject.astype(np.float32))
        near_sum = _window_sum(np.where(subject, z, np.float32(0)))
        ring = np.flatnonzero((near_count > 0) & ~subject & (components > 0))
        if not len(ring):
            return
        gap = flat_z[ring] - near_sum.ravel()[ring] / near_count.ravel()[ring]
        labels = flat_labels[ring]
        pixels = np.bincount(labels, minlength=count)
        gaps = np.bincount(labels, gap, count)
        behind_ok = (gaps < merge_behind_m * pixels) | (limb_like & (gaps < _LIMB_BEHIND_M * pixels))
        joins = (pixels > 0) & behind_ok
        if round_ >= _MERGE_ROUNDS:
            joins &= clear
        if not joins.any():
            return
        subject |= joins[components]


def _window_sum(image: np.ndarray) -> np.ndarray:
    """Sum over each pixel's _MERGE_WINDOW neighbourhood, zero beyond the image."""
    return cv2.boxFilter(image, -1, _MERGE_WINDOW, normalize=False, borderType=cv2.BORDER_CONSTANT)


def _grow_continuous(
    subject: np.ndarray, candidates: np.ndarray, z: np.ndarray, jump: float
) -> None:
    """Add (in place) candidates with an 8-neighbour in `subject` within `jump` in depth."""
    x, y, w, h = cv2.boundingRect(subject.view(np.uint8))
    window = np.s_[max(0, y - 1) : y + h + 1, max(0, x - 1) : x + w + 1]
    inside, depth = subject[window], z[window]
    rows, cols = inside.shape
    padded_inside, padded_depth = np.pad(inside, 1), np.pad(depth, 1)
    near = np.zeros(inside.shape, bool)
    for dy, dx in _NEIGHBOURS_8:
        shifted = np.s_[1 + dy : 1 + dy + rows, 1 + dx : 1 + dx + cols]
        near |= padded_inside[shifted] & (np.abs(padded_depth[shifted] - depth) <= jump)
    subject[window] |= candidates[window] & near


UNMEASURED_SURFACE_M = 1e-3  # a surface this near the camera hides any body behind it


def hiding_surfaces(depth: np.ndarray, pre: Preprocessed, edge_px: int) -> np.ndarray:
    """Where the subject is not, what may hide or touch the body there (see
    tracker.likelihood.render.ErrorModel): the measured depth of other surfaces (an occluder in front
    hides the body), minus the depth on the floor (a foot may touch it), and a tiny depth on
    unmeasured pixels within `edge_px` of the subject (edges dropped as flying pixels and
    dropouts say nothing about the body); 0 elsewhere (unmeasured, away from the subject)."""
    z = np.where(pre.valid, np.nan_to_num(np.asarray(depth, np.float32)), np.float32(0))
    out = np.where(pre.labels == FLOOR, -z, z).astype(np.float32)
    out[pre.subject_mask] = 0.0
    if edge_px > 0:
        size = 2 * edge_px + 1
        near = cv2.dilate(pre.subject_mask.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        out[near & ~pre.valid] = UNMEASURED_SURFACE_M
    return out

