"""The real-Kinect benchmark's choice of sequences and its tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.bench.kinect import _pooled, body_frame, body_frame_offsets, markdown, sequences
from tracker.io.recording import JOINT_NAMES


def test_sequences_come_in_action_order_and_can_be_picked(tmp_path: Path) -> None:
    (tmp_path / "Depth").mkdir()
    for a in (10, 2, 1, 27):
        (tmp_path / "Depth" / f"a{a}_s1_t1_depth.mat").write_bytes(b"")
    assert [p.name[:3] for p in sequences(tmp_path)] == ["a1_", "a2_", "a10", "a27"]
    picked = sequences(tmp_path, ["a1", "a27"])  # a1 is not a10
    assert [p.name for p in picked] == ["a1_s1_t1_depth.mat", "a27_s1_t1_depth.mat"]


def test_the_table_pools_frames_and_lists_every_joint() -> None:
    joints = {j: 50.0 for j in JOINT_NAMES}
    shares = {j: 0.9 for j in JOINT_NAMES}
    n = len(JOINT_NAMES)
    rows = [{"sequence": f"a{a}_s1_t1", "frames": frames,
             "icp": {"p_at_10cm": 0.9, "mean_error_mm": 50.0, "per_joint_mm": joints, "per_joint_p": shares,
                     "offset_sum_m": [[0.1 * frames, 0.0, -0.02 * frames]] * n, "offset_count": [frames] * n}}
            for a, frames in ((1, 10), (2, 30))]  # fmt: skip
    out = {"frames_per_sequence": 30, "rows": rows, "overall": {"icp": _pooled(rows, "icp")}}
    assert out["overall"]["icp"]["frames"] == 40
    text = markdown(out, ["icp"])
    assert "| a1_s1_t1 | 10 | 0.900 | 50.0 |" in text
    assert "| **all** | 40 | 0.900 | 50.0 |" in text
    # Every joint: its share within 10 cm, its mean distance, its offset pooled over all frames.
    assert all(f"| {j} | 0.90 | 50.0 | 100, 0, -20 |" in text for j in JOINT_NAMES)
    # A joint the reference lacks (Kinect has no neck of ours) is left out of the pooled figures.
    for r in rows:
        r["icp"]["per_joint_mm"] = {**joints, "neck": None}
        r["icp"]["per_joint_p"] = {**shares, "neck": None}
    pooled = _pooled(rows, "icp")
    assert np.isnan(pooled["per_joint_mm"]["neck"]) and pooled["per_joint_mm"]["head"] == 50.0
    assert "| neck | - | - | - |" in markdown({**out, "overall": {"icp": pooled}}, ["icp"])
    assert "not ground truth" in text


def test_offsets_are_read_in_the_body_s_own_axes() -> None:
    rng = np.random.default_rng(0)
    reference = rng.normal(0.0, 0.3, (5, len(JOINT_NAMES), 3))
    j = JOINT_NAMES.index
    reference[:, j("pelvis")] = 0.0
    reference[:, j("left_shoulder")], reference[:, j("right_shoulder")] = [0.2, -0.5, 0.0], [-0.2, -0.5, 0.0]
    reference[:, j("left_hip")], reference[:, j("right_hip")] = [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]
    frame = body_frame(reference)
    np.testing.assert_allclose(frame[0], [[0, -1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-12)
    # An estimate 5 cm below the reference's chest and 2 cm towards the camera, every frame.
    estimate = reference.copy()
    estimate[:, j("chest")] += [0.0, 0.05, -0.02]
    offsets = body_frame_offsets(estimate, reference)
    np.testing.assert_allclose(offsets[:, j("chest")], np.tile([-0.05, 0.0, 0.02], (5, 1)), atol=1e-12)
    assert np.abs(np.delete(offsets, j("chest"), axis=1)).max() < 1e-12
