"""UTD-MHAD's Kinect v1 sequences as recordings (`convert --format utd-mhad`).

UTD-MHAD (Chen, Jafari and Kehtarnavaz, ICIP 2015) ships one MATLAB file per sequence:
`Depth/aA_sS_tT_depth.mat` holds `d_depth`, uint16 (240, 320, N) millimetres, the person already
segmented (0 elsewhere); `Skeleton/aA_sS_tT_skeleton.mat` holds `d_skel`, (20, 3, N) metres, the
Kinect SDK's own skeleton in Kinect camera space (X to the sensor's left, Y up, Z forward).

The images are mirrored: their columns grow with X. Flipping the columns gives the contract's
camera (x right, y down, z forward), where a skeleton point is (-X, -Y, Z) and the nominal Kinect
v1 intrinsics at 320 x 240 (fx = fy = 285.6, cx = 159, cy = 120; a fit of the joints to the
person's pixels, not a calibration) put 92-100% of each sequence's joints on the person.

Kinect's skeleton runs a frame or two ahead of the depth images in these files; the converter
finds the lag from the arm joints and the depth (`skeleton_lag`) and pairs each depth frame with
the skeleton frame of its moment (`meta["skeleton_lag_frames"]`; the first frames get none).

The skeleton is mapped onto the contract's vocabulary as `gt_joints` where Kinect has a joint of
the same definition (`VOCABULARY_FROM_KINECT`: no neck or chest, the pelvis from the two hips); it
is Kinect's estimate, with its own conventions (hips higher and wider than anatomical), and meta
says so. No skeleton beside the depth file: the recording has no ground
truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.io.formats import FormatError
from tracker.io.recording import JOINT_NAMES, Intrinsics, RecordingError, save_recording

WIDTH, HEIGHT = 320, 240
FOCAL_PX, CX, CY = 285.6, 159.0, 120.0
FPS = 30.0

# The Kinect SDK's 20 joints, in the files' order.
KINECT_JOINTS: tuple[str, ...] = (
    "head", "shoulder_center", "spine", "hip_center",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand",
    "left_hip", "left_knee", "left_ankle", "left_foot",
    "right_hip", "right_knee", "right_ankle", "right_foot",
)  # fmt: skip

MAX_LAG = 3  # frames the skeleton may run ahead of the depth
ARM_JOINTS = ("left_elbow", "left_wrist", "left_hand", "right_elbow", "right_wrist", "right_hand")

# The Kinect joints each vocabulary joint is read from (their mean; the subject's own sides in
# both). The pelvis is by definition the midpoint of the two hip joints, which Kinect's
# hip_center is not (it sits about 10 cm higher); the neck (the base of the skull) and the chest
# (the sternum level of the spine) have no Kinect joint (its shoulder_center is at the base of
# the neck, its spine mid-torso, 10 and 21 cm below ours on the real sequences) and stay NaN.
VOCABULARY_FROM_KINECT: dict[str, tuple[str, ...]] = {
    "head": ("head",), "pelvis": ("left_hip", "right_hip"),
    **{f"{s}_{j}": (f"{s}_{j}",) for s in ("left", "right")
       for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")},
}  # fmt: skip


def skeleton_path(depth_path: Path) -> Path | None:
    """The skeleton file of a depth file: beside it, or in a `Skeleton` folder beside its folder."""
    name = depth_path.name.replace("_depth.mat", "_skeleton.mat")
    if name == depth_path.name:
        return None
    for candidate in (depth_path.with_name(name), depth_path.parent.parent / "Skeleton" / name):
        if candidate.is_file():
            return candidate
    return None


def _load(path: Path, key: str) -> np.ndarray:
    from scipy.io import loadmat

    try:
        data = loadmat(str(path))
    except Exception as exc:  # scipy raises several types for a corrupt or foreign file
        raise FormatError(f"{path} is not a readable MATLAB file ({exc}).") from None
    if key not in data:
        raise FormatError(f"{path} has no {key!r} array; is it a UTD-MHAD {key[2:]} file?")
    return np.asarray(data[key])


def read_depth(path: str | Path) -> np.ndarray:
    """(N, 240, 320) uint16 millimetres, columns flipped into the contract's camera."""
    raw = _load(Path(path), "d_depth")
    if raw.ndim == 2:
        raw = raw[:, :, None]
    if raw.ndim != 3 or raw.shape[:2] != (HEIGHT, WIDTH) or raw.shape[2] == 0:
        raise FormatError(f"{path}: d_depth is {raw.shape}, expected ({HEIGHT}, {WIDTH}, frames).")
    if not np.issubdtype(raw.dtype, np.integer):
        raise FormatError(f"{path}: d_depth is {raw.dtype}, expected integer millimetres.")
    return np.ascontiguousarray(np.transpose(raw, (2, 0, 1))[:, :, ::-1]).astype(np.uint16)


def read_kinect_skeleton(path: str | Path, frames: int) -> np.ndarray:
    """(N, 20, 3) float64 metres: all of Kinect's joints (KINECT_JOINTS order) in the contract's
    camera, NaN where Kinect gave none (all zeros). Its hand and foot joints, which the vocabulary
    lacks, are what hand and foot detections are compared with."""
    raw = _load(Path(path), "d_skel").astype(np.float64)
    if raw.ndim != 3 or raw.shape[:2] != (len(KINECT_JOINTS), 3):
        raise FormatError(f"{path}: d_skel is {raw.shape}, expected ({len(KINECT_JOINTS)}, 3, frames).")
    if raw.shape[2] != frames:
        raise FormatError(f"{path} has {raw.shape[2]} skeleton frames for {frames} depth frames.")
    kinect = np.transpose(raw, (2, 0, 1)) * np.array([-1.0, -1.0, 1.0])  # x right, y down
    kinect[~np.isfinite(kinect).all(axis=2) | (kinect[:, :, 2] <= 0.0)] = np.nan
    return kinect


def skeleton_lag(depth_mm: np.ndarray, kinect: np.ndarray, k: Intrinsics, max_lag: int = MAX_LAG) -> int:
    """How many frames Kinect's skeleton runs ahead of the depth images: the lag 0..max_lag at
    which most arm joints (the fastest) of skeleton frame i - lag fall on the person in depth
    frame i, within 15 cm of its depth. On UTD-MHAD subject 1 it is 1 or 2 frames in every
    sequence (at 2, 88% of the arm joints agree; at 0, 77%)."""
    arms = kinect[:, [KINECT_JOINTS.index(j) for j in ARM_JOINTS]]
    n = len(depth_mm)
    agree = []
    for lag in range(min(max_lag, n - 1) + 1):
        joints, depth = arms[: n - lag], depth_mm[lag:].astype(np.float64) * 0.001
        with np.errstate(invalid="ignore"):
            u = np.rint(k.fx * joints[..., 0] / joints[..., 2] + k.cx)
            v = np.rint(k.fy * joints[..., 1] / joints[..., 2] + k.cy)
        inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
        frame = np.broadcast_to(np.arange(len(joints))[:, None], inside.shape)
        seen = np.zeros(inside.shape)
        seen[inside] = depth[frame[inside], v[inside].astype(int), u[inside].astype(int)]
        agree.append(float(np.mean((seen > 0) & (np.abs(seen - joints[..., 2]) < 0.15))))
    return int(np.argmax(agree))


def vocabulary_joints(kinect: np.ndarray) -> np.ndarray:
    """(N, 20, 3) Kinect joints -> (N, 16, 3) float32 in the vocabulary (VOCABULARY_FROM_KINECT)."""
    out = np.full((len(kinect), len(JOINT_NAMES), 3), np.nan)
    for j, name in enumerate(JOINT_NAMES):
        sources = [KINECT_JOINTS.index(k) for k in VOCABULARY_FROM_KINECT.get(name, ())]
        if sources:
            out[:, j] = kinect[:, sources].mean(axis=1)
    return out.astype(np.float32)


def read_skeleton(path: str | Path, frames: int) -> np.ndarray:
    """(N, 16, 3) float32 metres in the contract's camera and vocabulary, frame by frame as the
    file pairs them; NaN where Kinect gave no joint (all zeros)."""
    return vocabulary_joints(read_kinect_skeleton(path, frames))


def convert_utd_mhad(src: str | Path, out: str | Path, fps: float | None = None) -> dict:
    """Write the recording of one UTD-MHAD depth file (with its skeleton where found); returns
    its meta."""
    src = Path(src)
    if not src.is_file():
        raise FormatError(f"{src} does not exist; pass a UTD-MHAD *_depth.mat file.")
    depth = read_depth(src)
    intrinsics = Intrinsics(FOCAL_PX, FOCAL_PX, CX, CY, WIDTH, HEIGHT)
    skeleton = skeleton_path(src)
    joints, lag = None, 0
    if skeleton is not None:
        kinect = read_kinect_skeleton(skeleton, len(depth))
        lag = skeleton_lag(depth, kinect, intrinsics)
        paired = np.full_like(kinect, np.nan)  # depth frame i goes with skeleton frame i - lag
        paired[lag:] = kinect[: len(kinect) - lag]
        joints = vocabulary_joints(paired)
    rate = float(fps if fps is not None else FPS)
    meta = {
        "format": "utd-mhad",
        "sensor": "Microsoft Kinect v1 (structured light)",
        "fps": rate,
        "source": f"UTD-MHAD (Chen, Jafari, Kehtarnavaz, ICIP 2015): {src.name}",
        "background_removed": True,
        "mirrored": "columns flipped from the dataset's mirrored images",
    }
    if skeleton is not None:
        meta["reference"] = (f"{skeleton.name}: the Kinect SDK's own skeleton estimate, not ground truth; "
                             "no neck or chest (Kinect has no joint of their definition), the pelvis "
                             "the midpoint of its two hips")  # fmt: skip
        meta["skeleton_lag_frames"] = lag  # the skeleton ran this far ahead; gt_joints paired back
    try:
        save_recording(out, depth, intrinsics, np.arange(len(depth)) / rate, meta,
                       gt_joints=joints, gt_joint_names=None if joints is None else JOINT_NAMES)  # fmt: skip
    except RecordingError as exc:
        raise FormatError(str(exc)) from None
    return meta
