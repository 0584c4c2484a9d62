"""Where the camera stands: floor plane, height, tilt and roll, estimated from the first frames.

Users put the camera on a shelf, a tripod or a wall, tilted down or turned to portrait; the
tracker's automatic start assumes a person standing upright in the image. The set-up says how
the image is turned (so it can be turned upright first, in whole quarter turns, which loses no
pixel) and lets results be given in a floor-aligned frame (`floor_frame`): y up, origin on the
floor below the camera, x the camera's right and z back towards the camera, both level. The
contract's camera-frame joints are never changed; the floor frame is an extra view of them.

The floor is searched by preprocessing's own floor fit in the image turned by each quarter turn
(so any roll near one, and tilts up to 50 degrees); a candidate must be a plane the subject
stands on, wider than a person, with almost nothing below it (preprocessing's own test), and of
those the one with most inliers off the subject and the walls wins. Frames
vote on the turn; the winner is refitted along the rays on its inliers of all frames.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from tracker.io.recording import Frame, Intrinsics, Recording
from tracker.observe.preprocess import PreprocessParams, preprocess

PRIOR_CONE_DEG = 50.0  # floor normals this far from the (turned) image's up are searched
TOUCH_M = 0.25  # the subject's lowest points (1st percentile) this near a plane: it stands on it ...
STANDING_M = 1.0  # ... and its highest (99th percentile) this far above it ...
AXIS_DEG = 35.0  # ... and its long axis at most this far from the plane's normal
FLOOR_WIDTH_M = 1.0  # a floor's points off the subject span at least this across the view
INLIER_M = 0.04  # a far floor seen at a grazing angle is noisy: 4 cm across at 4 m (SR4000)
REFIT_BANDS_M = (0.12, 0.08, 0.06, 0.04)  # the refit narrows its inlier band: a start off by a few cm
WALL_MARGIN_M = 0.15  # points this near a wall are left out of the floor: mixed pixels at its base
ROBUST_M = 0.02  # residual scale of the refit's Cauchy weights: stray points count little
RANSAC_ITERATIONS = 256  # the floor may be a thin strip at the image's edge: few random triples hit it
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
    found: list[tuple[int, np.ndarray, np.ndarray]] = []  # (turns, plane, (3, N) floor-like points)
    for frame in frames:
        if len(found) >= n_frames:
            break
        best = _floor_of_frame(frame, params)
        if best is not None:
            found.append(best)
    if not found:
        return None
    winner = int(np.argmax(np.bincount([f[0] for f in found], minlength=4)))
    planes = [plane for turns, plane, _ in found if turns == winner]
    clouds = [cloud for turns, _, cloud in found if turns == winner]
    plane = max(planes, key=lambda pl: sum(_inliers(pl, c).sum() for c in clouds))
    plane = _refit(plane, clouds)
    return CameraSetup(plane, len(found))


def _floor_of_frame(frame: Frame, params: PreprocessParams) -> tuple[int, np.ndarray, np.ndarray] | None:
    """The best floor candidate of one frame: (quarter turns, plane, (3, N) points that may be
    floor: valid, not the subject (its feet) and not on a wall), in the frame's camera."""
    best: tuple[int, int, np.ndarray, np.ndarray] | None = None
    for turns in range(4):
        # Turned upright for this roll, the floor is searched in the lower image as the tracker does.
        upright = replace(frame, depth=turn_images(frame.depth, -turns), amplitude=None, gt_joints=None,
                          intrinsics=turn_intrinsics(frame.intrinsics, -turns))  # fmt: skip
        pre = preprocess(upright, replace(params, floor_max_tilt_deg=PRIOR_CONE_DEG,
                                          floor_ransac_iterations=RANSAC_ITERATIONS))  # fmt: skip
        plane = pre.floor_plane
        # A floor is what the person stands on: a plane that leaves no subject (a person's own
        # front, in a view whose background was removed) is none.
        if plane is None or not len(pre.points) or not _stands_on(pre.points, plane):
            continue
        cloud = upright.intrinsics.backproject(upright.depth).reshape(-1, 3).T.astype(np.float64)
        near_subject = cv2.dilate(pre.subject_mask.view(np.uint8), np.ones((7, 7), np.uint8)) > 0
        free = (pre.valid & ~near_subject).ravel()  # feet, and the mixed pixels around them
        for wall in pre.background_planes:
            free &= np.abs(wall[:3] @ cloud + wall[3]) >= WALL_MARGIN_M
        back = turn_matrix(turns)  # the upright camera's points -> this camera's
        on = _inliers(plane, cloud[:, free])
        across = cloud[0, free][on]  # the upright camera's x: across the floor in view
        if len(across) < 3 or np.subtract(*np.percentile(across, [95.0, 5.0])) < FLOOR_WIDTH_M:
            continue  # narrower than a floor under someone standing: part of a person, a box top
        score = int(on.sum())
        if best is None or score > best[0]:
            best = (score, turns, np.append(back @ plane[:3], plane[3]), back @ cloud[:, free])
    return None if best is None else best[1:]


def _stands_on(points: np.ndarray, plane: np.ndarray) -> bool:
    """Whether the subject's (N, 3) points stand on the plane: the lowest near it, the highest
    well above it, and the body's long axis along its normal (not a wall, a ceiling, or a plane
    cutting the corner of floor and wall)."""
    low, high = np.percentile(points @ plane[:3] + plane[3], [1.0, 99.0])
    spread = points - points.mean(axis=0)
    axis = np.linalg.eigh(spread.T @ spread)[1][:, -1]
    upright = abs(axis @ plane[:3]) > math.cos(math.radians(AXIS_DEG))
    return bool(low < TOUCH_M and high > STANDING_M and upright)


def _refit(plane: np.ndarray, clouds: list[np.ndarray]) -> np.ndarray:
    """The plane through the inliers of `plane` in all `clouds`, fitted along the rays.

    Depth noise lies along each pixel's ray, which at a floor's grazing angles is almost level,
    so a perpendicular (total) least-squares fit tilts the plane by a degree or more. On a plane
    n . p + d = 0 the inverse depth is linear in the pixel's exact ray (x/z, y/z, 1):
    1/z = -(n . ray) / d, so an ordinary least-squares fit of 1/z has no such bias; each point is
    weighted by its squared incidence cosine, since grazing returns are the noisiest.
    """
    plane = plane / np.linalg.norm(plane[:3])
    for band in REFIT_BANDS_M:
        pts = np.concatenate([c[:, _inliers(plane, c, band)] for c in clouds], axis=1)
        if pts.shape[1] < 3:
            break
        rays = pts / pts[2]
        cosine = np.abs(plane[:3] @ rays) / np.linalg.norm(rays, axis=0)
        weight = cosine / np.sqrt(1.0 + ((plane[:3] @ pts + plane[3]) / ROBUST_M) ** 2)  # Cauchy
        coef = np.linalg.lstsq((rays * weight).T, weight / pts[2], rcond=None)[0]
        plane = np.append(-coef, 1.0) / np.linalg.norm(coef)
    return plane


def _inliers(plane: np.ndarray, cloud: np.ndarray, band: float = INLIER_M) -> np.ndarray:
    """(N,) bool: points of a (3, N) cloud within `band` of the plane."""
    return np.abs(plane[:3] @ cloud + plane[3]) < band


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
