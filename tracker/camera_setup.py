"""Where the camera stands: floor plane, height, tilt and roll, estimated from the first frames.

Users put the camera on a shelf, a tripod or a wall, tilted down or turned to portrait; the
tracker's automatic start assumes a person standing upright in the image. The set-up says how
the image is turned (so it can be turned upright first, in whole quarter turns, which loses no
pixel) and lets results be given in a floor-aligned frame (`floor_frame`): y up, origin on the
floor below the camera, x the camera's right and z back towards the camera, both level. The
contract's camera-frame joints are never changed; the floor frame is an extra view of them.

The floor is searched with preprocessing's RANSAC from four priors for "up" (the image's up,
right, down and left, so any roll near a quarter turn and tilts up to 50 degrees); a candidate
must be a plane the subject stands on (its lowest points near it), and of those the plane with
most inliers wins. Frames vote; the winner is refitted on its inliers of all frames.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from tracker.params import TrackerParams
from tracker.preprocess import PreprocessParams, preprocess
from tracker.recording import Frame, Intrinsics, Recording
from tracker.results import TrackResult
from tracker.track import track_recording

UP_PRIORS = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0))  # roll 0, 90, 180, 270
PRIOR_CONE_DEG = 50.0
TOUCH_M = 0.25  # the subject's lowest points (1st percentile) this near a plane: it stands on it ...
STANDING_M = 1.0  # ... and its highest (99th percentile) this far above it
REFIT_INLIER_M = 0.04  # a far floor seen at a grazing angle is noisy: 4 cm across at 4 m (SR4000)
RANSAC_ITERATIONS = 256  # the floor may be a thin strip at the image's edge: few random triples hit it
MIN_INLIER_FRACTION = 0.03  # of the whole image's points; candidates are checked by the subject instead
ONE_TURN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Camera-frame points before -> after turning the image 90 degrees clockwise (np.rot90(k=-1))."""


@dataclass(frozen=True)
class CameraSetup:
    """The camera relative to the floor. floor_plane: (4,) n, d in the camera frame with n the
    unit up direction and d the camera's height (n . p + d = 0 on the floor); tilt_deg: optical
    axis below the horizon (negative: looking up); roll_deg: where up points in the image,
    clockwise from the image's up, -180..180 (90: turned to portrait, up to the image's right)."""

    floor_plane: np.ndarray
    frames: int

    @property
    def up(self) -> np.ndarray:
        return np.asarray(self.floor_plane[:3], np.float64)

    @property
    def height_m(self) -> float:
        return float(self.floor_plane[3])

    @property
    def tilt_deg(self) -> float:
        return math.degrees(math.asin(float(np.clip(-self.up[2], -1.0, 1.0))))

    @property
    def roll_deg(self) -> float:
        return math.degrees(math.atan2(self.up[0], -self.up[1]))

    @property
    def quarter_turns(self) -> int:
        """Whole clockwise quarter turns nearest the roll: turning the image back by these
        leaves the person within 45 degrees of upright."""
        return round(self.roll_deg / 90.0) % 4

    def floor_frame(self) -> np.ndarray:
        """(4, 4) transform from camera-frame points to the floor frame (see module docstring)."""
        y = self.up
        back = -(np.array([0.0, 0.0, 1.0]) - y[2] * y)  # the optical axis, levelled, reversed
        if np.linalg.norm(back) < 1e-6:  # looking straight down: the image's down is "back"
            back = np.array([0.0, 1.0, 0.0]) - y[1] * y
        z = back / np.linalg.norm(back)
        rot = np.stack([np.cross(y, z), y, z])
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = rot @ (self.height_m * y)
        return out

    def to_floor(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> the floor frame (NaN stays NaN)."""
        m = self.floor_frame()
        return np.asarray(points, np.float64) @ m[:3, :3].T + m[:3, 3]


def estimate_setup(frames: Iterable[Frame], n_frames: int = 5,
                   params: PreprocessParams | None = None) -> CameraSetup | None:  # fmt: skip
    """The set-up from the first `n_frames` frames that show a floor; None when none does."""
    params = params or PreprocessParams()
    found: list[tuple[int, np.ndarray, np.ndarray]] = []  # (prior, plane, (3, N) valid points)
    for frame in frames:
        if len(found) >= n_frames:
            break
        best = _floor_of_frame(frame, params)
        if best is not None:
            found.append(best)
    if not found:
        return None
    votes = np.bincount([f[0] for f in found], minlength=len(UP_PRIORS))
    winner = int(np.argmax(votes))
    planes = [plane for prior, plane, _ in found if prior == winner]
    clouds = [cloud for prior, _, cloud in found if prior == winner]
    plane = max(planes, key=lambda pl: sum(_inliers(pl, c).sum() for c in clouds))
    plane = _refit(plane, clouds)
    return CameraSetup(plane, len(found))


def _floor_of_frame(frame: Frame, params: PreprocessParams) -> tuple[int, np.ndarray, np.ndarray] | None:
    """The best floor candidate of one frame: (prior index, plane, (3, N) points that may be
    floor: valid, not the subject (its feet) and not on a background plane (a wall's base))."""
    cloud = frame.intrinsics.backproject(frame.depth).reshape(-1, 3).T.astype(np.float64)
    best: tuple[float, int, np.ndarray, np.ndarray] | None = None
    for i, prior in enumerate(UP_PRIORS):
        p = replace(params, floor_up=prior, floor_max_tilt_deg=PRIOR_CONE_DEG, floor_search_fraction=1.0,
                    floor_ransac_iterations=RANSAC_ITERATIONS, floor_min_inlier_fraction=MIN_INLIER_FRACTION)
        pre = preprocess(frame, p)
        plane = pre.floor_plane
        if plane is None:
            continue
        if len(pre.points):
            low, high = np.percentile(pre.points @ plane[:3] + plane[3], [1.0, 99.0])
            if low > TOUCH_M or high < STANDING_M:
                continue  # nobody stands on it: a wall, a ceiling, a plane through the body
        free = (pre.valid & ~pre.subject_mask).ravel()
        for wall in pre.background_planes:
            free &= np.abs(wall[:3] @ cloud + wall[3]) >= params.background_inlier_m
        score = float(_inliers(plane, cloud[:, pre.valid.ravel()]).mean())
        if best is None or score > best[0]:
            best = (score, i, plane, cloud[:, free])
    return None if best is None else best[1:]


def _refit(plane: np.ndarray, clouds: list[np.ndarray]) -> np.ndarray:
    """The plane through the inliers of `plane` in all `clouds`, fitted along the rays.

    Depth noise lies along each pixel's ray, which at a floor's grazing angles is almost level,
    so a perpendicular (total) least-squares fit tilts the plane by a degree or more. On a plane
    n . p + d = 0 the inverse depth is linear in the pixel's exact ray (x/z, y/z, 1):
    1/z = -(n . ray) / d, so an ordinary least-squares fit of 1/z has no such bias; each point is
    weighted by its squared incidence cosine, since grazing returns are the noisiest.
    """
    plane = plane / np.linalg.norm(plane[:3])
    for _ in range(3):
        pts = np.concatenate([c[:, _inliers(plane, c)] for c in clouds], axis=1)
        if pts.shape[1] < 3:
            break
        rays = pts / pts[2]
        cosine = np.abs(plane[:3] @ rays) / np.linalg.norm(rays, axis=0)
        coef = np.linalg.lstsq((rays * cosine).T, cosine / pts[2], rcond=None)[0]
        plane = np.append(-coef, 1.0) / np.linalg.norm(coef)
    return plane


def _inliers(plane: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """(N,) bool: points of a (3, N) cloud within REFIT_INLIER_M of the plane."""
    return np.abs(plane[:3] @ cloud + plane[3]) < REFIT_INLIER_M


def turn_matrix(turns: int) -> np.ndarray:
    """(3, 3) camera-frame points before -> after turning the image `turns` quarter turns
    clockwise (negative: anticlockwise)."""
    return np.linalg.matrix_power(ONE_TURN, turns % 4)


def turn_intrinsics(k: Intrinsics, turns: int) -> Intrinsics:
    """The camera of an image turned `turns` quarter turns clockwise."""
    for _ in range(turns % 4):
        k = Intrinsics(k.fy, k.fx, k.height - 1 - k.cy, k.cx, k.height, k.width)
    return k


def turn_images(images: np.ndarray, turns: int) -> np.ndarray:
    """(..., H, W) images turned `turns` quarter turns clockwise."""
    return np.ascontiguousarray(np.rot90(images, -turns, axes=(-2, -1)))


def turned_recording(rec: Recording, turns: int) -> Recording:
    """The recording as a camera turned `turns` quarter turns clockwise would have seen it:
    images, intrinsics and ground truth turned together."""
    gt = rec.gt_joints
    if gt is not None:
        gt = (gt.astype(np.float64) @ turn_matrix(turns).T).astype(np.float32)
    return replace(
        rec, depth=turn_images(rec.depth, turns), intrinsics=turn_intrinsics(rec.intrinsics, turns),
        amplitude=None if rec.amplitude is None else turn_images(rec.amplitude, turns), gt_joints=gt,
    )  # fmt: skip


def track_with_setup(rec: Recording, params: TrackerParams, setup: CameraSetup) -> TrackResult:
    """Track `rec` as an upright camera would see it: the images turned back by the set-up's
    quarter turns and the floor searched around its "up"; joints come back in `rec`'s camera
    frame (the `state` stays the turned camera's; extras say how it was turned)."""
    turns = setup.quarter_turns
    up = turn_matrix(-turns) @ setup.up
    p = replace(params, preprocess=replace(params.preprocess, floor_up=tuple(float(x) for x in up)))
    result = track_recording(turned_recording(rec, -turns), p)
    back = turn_matrix(turns).T
    extras = {k: (v @ back).astype(np.float32) if k == "joints_raw" else v for k, v in result.extras.items()}
    extras.update(camera_turns=np.array(turns), floor_plane=setup.floor_plane)
    return replace(result, joints=(result.joints @ back).astype(np.float32), extras=extras)
