"""UTD-MHAD's Kinect v1 files as recordings: mirroring, the skeleton's camera and vocabulary,
finding the skeleton, and files that cannot be converted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED
from scipy.io import savemat

from tracker.io.formats import FormatError
from tracker.io.formats.convert import convert, detect_format
from tracker.io.formats.utd_mhad import KINECT_JOINTS
from tracker.io.recording import JOINT_NAMES, gt_in_vocabulary, load_recording

UTD = SHARED / "realdata" / "utd_mhad_s1"


def _dataset(root: Path, frames: int = 3, skeleton_frames: int | None = None) -> Path:
    """A two-folder dataset like UTD-MHAD's: a bright square left of centre in the mirrored image,
    and a skeleton whose joints all sit 2.5 m away, the head at Kinect X = 0.4, Y = 0.5."""
    depth = np.zeros((240, 320, frames), np.uint16)
    depth[100:110, 30:40, :] = 2500
    skel = np.zeros((len(KINECT_JOINTS), 3, frames if skeleton_frames is None else skeleton_frames))
    skel[:, 2] = 2.5
    skel[KINECT_JOINTS.index("head"), 0] = 0.4
    skel[KINECT_JOINTS.index("head"), 1] = 0.5
    skel[KINECT_JOINTS.index("right_knee"), 0] = -0.2
    skel[KINECT_JOINTS.index("hip_center"), 1] = 0.1  # Kinect's hip centre above its hips
    skel[KINECT_JOINTS.index("left_hip"), 0], skel[KINECT_JOINTS.index("right_hip"), 0] = 0.12, -0.1
    (root / "Depth").mkdir()
    (root / "Skeleton").mkdir()
    savemat(root / "Depth" / "a1_s1_t1_depth.mat", {"d_depth": depth})
    savemat(root / "Skeleton" / "a1_s1_t1_skeleton.mat", {"d_skel": skel})
    return root / "Depth" / "a1_s1_t1_depth.mat"


def test_a_sequence_is_unmirrored_into_the_contract_camera_with_kinect_joints(tmp_path: Path) -> None:
    src = _dataset(tmp_path)
    assert detect_format(src) == "utd-mhad"
    meta = convert(src, tmp_path / "a1.npz")
    rec = load_recording(tmp_path / "a1.npz")
    assert len(rec) == 3 and rec.depth.shape[1:] == (240, 320)
    assert (rec.depth[:, 100:110, 280:290] == 2500).all()  # columns 30-39 flipped to 319-30 .. 319-39
    assert np.count_nonzero(rec.depth[0]) == 100
    gt = gt_in_vocabulary(rec)
    assert np.allclose(gt[:, JOINT_NAMES.index("head")], (-0.4, -0.5, 2.5))
    assert np.allclose(gt[:, JOINT_NAMES.index("right_knee")], (0.2, 0.0, 2.5))
    hips = gt[:, [JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")]].mean(axis=1)
    assert np.allclose(gt[:, JOINT_NAMES.index("pelvis")], hips)  # not Kinect's higher hip centre
    assert np.allclose(hips, (-0.01, 0.0, 2.5))
    assert np.isnan(gt[:, [JOINT_NAMES.index("neck"), JOINT_NAMES.index("chest")]]).all()
    k = rec.intrinsics
    assert (k.fx, k.cx, k.cy) == (285.6, 159.0, 120.0)
    assert meta["fps"] == 30.0 and "not ground truth" in meta["reference"]
    assert np.allclose(np.diff(rec.timestamps), 1 / 30.0)


def test_a_sequence_without_its_skeleton_converts_without_ground_truth(tmp_path: Path) -> None:
    src = _dataset(tmp_path)
    (tmp_path / "Skeleton" / "a1_s1_t1_skeleton.mat").unlink()
    meta = convert(src, tmp_path / "a1.npz")
    assert "reference" not in meta
    assert load_recording(tmp_path / "a1.npz").gt_joints is None


@pytest.mark.parametrize("broken", ["frames", "shape", "corrupt", "missing"])
def test_files_that_cannot_be_converted_are_refused_in_one_line(tmp_path: Path, broken: str) -> None:
    src = _dataset(tmp_path, skeleton_frames=2 if broken == "frames" else None)
    if broken == "shape":
        savemat(src, {"d_depth": np.zeros((120, 160, 2), np.uint16)})
    elif broken == "corrupt":
        src.write_bytes(b"MATLAB 5.0 MAT-file" + bytes(50))
    elif broken == "missing":
        src = tmp_path / "Depth" / "a2_s1_t1_depth.mat"
    with pytest.raises(FormatError) as err:
        convert(src, tmp_path / "out.npz", "utd-mhad")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out.npz").exists()


def test_the_real_sequences_joints_fall_on_the_person(tmp_path: Path) -> None:
    src = UTD / "Depth" / "a1_s1_t1_depth.mat"
    if not src.is_file():
        pytest.skip(f"no UTD-MHAD sequences at {UTD}")
    convert(src, tmp_path / "a1.npz")
    rec = load_recording(tmp_path / "a1.npz")
    gt = gt_in_vocabulary(rec)
    # Kinect has no joint of the neck's or the chest's definition; the pelvis is its hips' midpoint.
    known = np.isfinite(gt).all(axis=2)
    lag = rec.meta["skeleton_lag_frames"]
    assert 1 <= lag <= 2  # the skeleton runs ahead of the depth: paired back
    assert not known[:, [JOINT_NAMES.index("neck"), JOINT_NAMES.index("chest")]].any()
    assert known[lag:, JOINT_NAMES.index("pelvis")].all() and not known[:lag].any()
    k = rec.intrinsics
    with np.errstate(invalid="ignore"):
        u = np.round(k.fx * np.nan_to_num(gt[..., 0]) / gt[..., 2] + k.cx)
        v = np.round(k.fy * np.nan_to_num(gt[..., 1]) / gt[..., 2] + k.cy)
    inside = known & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    frame = np.broadcast_to(np.arange(len(gt))[:, None], u.shape)
    on_person = np.zeros(u.shape, bool)
    on_person[inside] = rec.depth[frame[inside], v[inside].astype(int), u[inside].astype(int)] > 0
    assert on_person[known].mean() > 0.9, on_person[known].mean()


def test_a_skeleton_running_ahead_of_the_depth_is_paired_back(tmp_path: Path) -> None:
    """A hand that moves across the image: the skeleton shows each position two frames before the
    depth does, and the converter pairs depth frame i with skeleton frame i - 2."""
    frames, lag = 8, 2
    depth = np.zeros((240, 320, frames), np.uint16)
    skel = np.zeros((len(KINECT_JOINTS), 3, frames))
    for i in range(frames):
        seen = i - lag  # the hand's position the depth shows at frame i
        if seen >= 0:
            depth[100:110, 40 + 20 * seen : 50 + 20 * seen, i] = 2500  # mirrored columns
        x = -((319 - (45 + 20 * i)) - 159) * 2.5 / 285.6  # Kinect X of raw column 45 + 20 i (mirrored)
        for name in ("left_hand", "left_wrist", "left_elbow", "right_hand", "right_wrist", "right_elbow"):
            skel[KINECT_JOINTS.index(name), :, i] = (x, (120 - 105) * 2.5 / 285.6, 2.5)
    (tmp_path / "Depth").mkdir()
    (tmp_path / "Skeleton").mkdir()
    savemat(tmp_path / "Depth" / "a1_s1_t1_depth.mat", {"d_depth": depth})
    savemat(tmp_path / "Skeleton" / "a1_s1_t1_skeleton.mat", {"d_skel": skel})
    meta = convert(tmp_path / "Depth" / "a1_s1_t1_depth.mat", tmp_path / "a1.npz")
    assert meta["skeleton_lag_frames"] == lag
    gt = gt_in_vocabulary(load_recording(tmp_path / "a1.npz"))
    wrist = gt[:, JOINT_NAMES.index("left_wrist")]
    assert np.isnan(wrist[:lag]).all()
    k = load_recording(tmp_path / "a1.npz")
    for i in range(lag, frames):  # each paired joint lies on the hand the depth shows
        u = round(k.intrinsics.fx * wrist[i, 0] / wrist[i, 2] + k.intrinsics.cx)
        v = round(k.intrinsics.fy * wrist[i, 1] / wrist[i, 2] + k.intrinsics.cy)
        assert k.depth[i, v, u] == 2500, i
