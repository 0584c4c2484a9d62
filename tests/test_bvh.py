"""tracker.bench.bvh: forward kinematics on hand-written files, errors, and the real clips."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from helpers import DATA
from scipy.spatial.transform import Rotation

from tracker.bench.bvh import LANDMARKS, BvhError, Motion, load_motion, parse_bvh

CLIPS = {
    "cgspeed_motionbuilder": "mb_12_03_walk.bvh",
    "cgspeed_3dsmax": "max_131_01.bvh",
    "hip_abdomen_43": "daz_02_01_walk.bvh",
}
AT = {name: i for i, name in enumerate(LANDMARKS)}

# Root a (translated, turned about Z), joint b one unit along +X, an End Site one further.
# Frame 1: root at (1, 2, 3) turned 90 degrees about Z. Frame 2: b turned Z 90 then X 90.
TINY = """HIERARCHY
ROOT a
{
  OFFSET 0 0 0
  CHANNELS 4 Xposition Yposition Zposition Zrotation
  JOINT b
  {
    OFFSET 1 0 0
    CHANNELS 2 Zrotation Xrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.1
1 2 3 90 0 0
0 0 0 0 90 90
"""


def write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def clips(motion_dir: Path) -> dict[str, Motion]:
    return {family: load_motion(motion_dir / name) for family, name in CLIPS.items()}


def header_frames(path: Path) -> int:
    match = re.search(r"^Frames:\s*(\d+)", path.read_text(), flags=re.MULTILINE)
    assert match is not None
    return int(match.group(1))


def test_fk_of_a_tiny_file(tmp_path: Path) -> None:
    bvh = parse_bvh(write(tmp_path, TINY))
    assert bvh.skeleton.names == ("a", "b", "b_End")
    np.testing.assert_allclose(bvh.rest_positions, [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)
    # Frame 1: the root's Z turn carries +X to +Y.
    np.testing.assert_allclose(bvh.positions[0], [[1, 2, 3], [1, 3, 3], [1, 4, 3]], atol=1e-12)
    # Frame 2: R_b = Rz(90) @ Rx(90) carries +X to +Y (the other order would give +Z).
    np.testing.assert_allclose(bvh.positions[1], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-12)
    expected = Rotation.from_euler("ZX", [90, 90], degrees=True).as_matrix()
    np.testing.assert_allclose(bvh.rotations[1, 1], expected, atol=1e-12)
    np.testing.assert_allclose(bvh.rotations[1, 2], expected, atol=1e-12)


def test_fk_applies_channels_in_listed_order_as_intrinsic_euler(tmp_path: Path) -> None:
    angles = np.array([[30.0, -50.0, 75.0], [-120.0, 10.0, 200.0]])
    text = (
        TINY.replace("CHANNELS 2 Zrotation Xrotation", "CHANNELS 3 Zrotation Xrotation Yrotation")
        .replace("1 2 3 90 0 0", "0 0 0 0 " + " ".join(map(str, angles[0])))
        .replace("0 0 0 0 90 90", "0 0 0 0 " + " ".join(map(str, angles[1])))
    )
    bvh = parse_bvh(write(tmp_path, text))
    expected = Rotation.from_euler("ZXY", angles, degrees=True).as_matrix()
    np.testing.assert_allclose(bvh.rotations[:, 1], expected, atol=1e-12)
    np.testing.assert_allclose(bvh.positions[:, 2], [1, 0, 0] + expected[:, :, 0], atol=1e-12)


@pytest.mark.parametrize(
    ("old", "new", "problem"),
    [
        ("CHANNELS 2 Zrotation Xrotation", "CHANNELS 3 Zrotation Xrotation", "declares 3 channels"),
        ("OFFSET 1 0 0\n    CHANNELS", "OFSET 1 0 0\n    CHANNELS", "unknown keyword 'OFSET'"),
        ("OFFSET 1 0 0\n    CHANNELS", "OFFSET 1 x 0\n    CHANNELS", "'x' where an OFFSET value"),
        ("1 2 3 90 0 0", "1 2 3 90 0", "has 5 values but the HIERARCHY declares 6 channels"),
        ("1 2 3 90 0 0", "1 2 3 ninety 0 0", "not a number"),
        ("Frames: 2", "Frames: 3", "only 2 frames follow, so the file is truncated"),
        ("0 0 0 0 90 90\n", "0 0 0 0", "stops after 4 of the 6 values of a frame, so the file is"),
    ],
)
def test_malformed_files_raise_one_clear_sentence(
    tmp_path: Path, old: str, new: str, problem: str
) -> None:
    assert old in TINY
    path = write(tmp_path, TINY.replace(old, new), "broken.bvh")
    with pytest.raises(BvhError) as caught:
        parse_bvh(path)
    message = str(caught.value)
    assert problem in message
    assert str(path) in message
    assert "\n" not in message and message.endswith(".")


def test_truncated_real_clip(tmp_path: Path) -> None:
    """On the first frames of a real clip (in the repository, so that a clone runs it too)."""
    clip = DATA / "mb_12_03_walk_first8.bvh"
    assert parse_bvh(clip).positions.shape[0] == 8  # whole, it parses
    text = clip.read_text()
    path = write(tmp_path, text[: len(text) * 2 // 3], "cut.bvh")
    with pytest.raises(BvhError, match=r"cut\.bvh: line \d+ stops after \d+ of the 96 values"):
        parse_bvh(path)
    with pytest.raises(BvhError, match="no MOTION line, so it is truncated"):
        parse_bvh(write(tmp_path, text[:2000], "cut.bvh"))


def test_unknown_family_is_refused(tmp_path: Path) -> None:
    with pytest.raises(BvhError, match="match none of the known families"):
        load_motion(write(tmp_path, TINY))


def test_one_clip_of_each_family_loads(clips: dict[str, Motion]) -> None:
    for family, motion in clips.items():
        assert motion.family == family
        assert motion.source == CLIPS[family]
        assert motion.names == LANDMARKS and len(LANDMARKS) == 24
        assert motion.fps == 120.0
        assert motion.positions.shape == (motion.n_frames, 24, 3)
        assert motion.rotations.shape == (motion.n_frames, 24, 3, 3)
        assert motion.positions.dtype == motion.rotations.dtype == np.float64
        assert np.isfinite(motion.positions).all()


def test_added_lead_frames_are_dropped(clips: dict[str, Motion], motion_dir: Path) -> None:
    # MotionBuilder: cgspeed's T-pose. 3dsMax: none in these files (frame 0 is capture).
    # 43-joint: a zero pose and four frames blending out of it.
    expected_first = {"cgspeed_motionbuilder": 1, "cgspeed_3dsmax": 0, "hip_abdomen_43": 5}
    for family, motion in clips.items():
        assert motion.first_frame == expected_first[family], family
        assert motion.n_frames == header_frames(motion_dir / CLIPS[family]) - motion.first_frame
        # What is left starts as ordinary capture, not as a jump (7 to 120 m/s if kept).
        step = np.linalg.norm(np.diff(motion.positions, axis=0), axis=2).max(axis=1)
        assert step[:10].max() < np.percentile(step, 99), family


def test_sizes_are_plausible_in_metres(clips: dict[str, Motion]) -> None:
    for family, motion in clips.items():
        rest = motion.rest_positions
        thigh = np.linalg.norm(rest[AT["l_hip"]] - rest[AT["l_knee"]])
        shin = np.linalg.norm(rest[AT["l_knee"]] - rest[AT["l_ankle"]])
        assert 0.7 < thigh + shin < 1.0, family
        # The floor is y = 0 in these files: the lowest toe reaches it.
        toes = motion.positions[:, [AT["l_toe"], AT["r_toe"]], 1]
        assert abs(np.percentile(toes.min(axis=1), 1)) < 0.1, family
        # Standing height: head top over the pelvis at rest (the rest legs may splay), plus
        # the straight leg, plus how high the ankle stays above the floor in the clip.
        ankles = motion.positions[:, [AT["l_ankle"], AT["r_ankle"]], 1]
        height = (
            rest[AT["head_top"], 1]
            - rest[AT["pelvis"], 1]
            + thigh
            + shin
            + np.percentile(ankles.min(axis=1), 5)
        )
        assert 1.4 < height < 2.0, family


def test_left_is_plus_x_and_the_subject_faces_plus_z_at_rest(clips: dict[str, Motion]) -> None:
    for family, motion in clips.items():
        rest = motion.rest_positions
        for name in LANDMARKS:
            if name.startswith("l_"):
                left, right = rest[AT[name], 0], rest[AT["r" + name[1:]], 0]
                if name == "l_clavicle" and family.startswith("cgspeed"):
                    assert left == pytest.approx(right), family  # both on the midline
                else:
                    assert left > right + 0.02, (family, name)
        for side in "lr":
            assert rest[AT[f"{side}_toe"], 2] > rest[AT[f"{side}_ankle"], 2] + 0.05, family
        assert rest[AT["head_top"], 1] > rest[AT["neck_base"], 1] > rest[AT["pelvis"], 1]


def test_rotations_carry_rest_segments_to_posed_ones(clips: dict[str, Motion]) -> None:
    # Each of these landmarks is the BVH parent of the next, so the world rotation of the
    # first, relative to the zero pose, turns the rest segment into the posed one.
    segments = [("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle")]
    for family, motion in clips.items():
        rot = motion.rotations
        identity = np.broadcast_to(np.eye(3), rot.shape)
        np.testing.assert_allclose(rot @ rot.swapaxes(-1, -2), identity, atol=1e-9)
        for side in "lr":
            for a, b in segments:
                i, j = AT[f"{side}_{a}"], AT[f"{side}_{b}"]
                posed = motion.positions[:, j] - motion.positions[:, i]
                rest = motion.rest_positions[j] - motion.rest_positions[i]
                np.testing.assert_allclose(rot[:, i] @ rest, posed, atol=1e-9, err_msg=family)


def test_resampling_to_25_fps(clips: dict[str, Motion], motion_dir: Path) -> None:
    source = clips["cgspeed_motionbuilder"]
    motion = load_motion(motion_dir / CLIPS["cgspeed_motionbuilder"], fps=25)
    assert motion.fps == 25.0
    assert motion.n_frames == int(source.duration * 25) + 1
    assert motion.duration == pytest.approx(source.duration, abs=1 / 25)
    # t = 0.2 s is source frame 24 exactly; t = 0.04 s lies 80% of the way from 4 to 5.
    np.testing.assert_allclose(motion.positions[5], source.positions[24], atol=1e-12)
    np.testing.assert_allclose(motion.rotations[5], source.rotations[24], atol=1e-9)
    between = 0.2 * source.positions[4] + 0.8 * source.positions[5]
    np.testing.assert_allclose(motion.positions[1], between, atol=1e-12)
    np.testing.assert_allclose(motion.rest_positions, source.rest_positions)
