"""The real-Kinect benchmark's choice of sequences and its tables."""

from __future__ import annotations

from pathlib import Path

from tracker.bench.kinect import markdown, sequences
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
    row = {"sequence": "a1_s1_t1", "frames": 10,
           "icp": {"p_at_10cm": 0.9, "mean_error_mm": 50.0, "per_joint_mm": joints}}  # fmt: skip
    pooled = {"p_at_10cm": 0.9, "mean_error_mm": 50.0, "frames": 10, "per_joint_mm": joints}
    out = {"frames_per_sequence": 10, "rows": [row], "overall": {"icp": pooled}}
    text = markdown(out, ["icp"])
    assert "| a1_s1_t1 | 10 | 0.900 | 50.0 |" in text
    assert "| **all** | 10 | 0.900 | 50.0 |" in text
    assert all(f"| {j} | 50.0 |" in text for j in JOINT_NAMES)
    assert "not ground truth" in text
