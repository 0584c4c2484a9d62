"""Replaying association variants from the same tracked states (`bench association`)."""

import dataclasses
import json
from pathlib import Path

import pytest
from helpers import RECORDINGS

from tracker.bench.__main__ import UserError, _variant
from tracker.bench.association import replay, run_association_bench, summarise, variant_params
from tracker.io.recording import load_recording
from tracker.params import TrackerParams

QUICK_START = {"init": {"fit_body": False, "limb_restarts": 0}}


def test_the_default_replays_the_tracker_and_variants_differ_from_the_same_state(tmp_path: Path) -> None:
    rec = load_recording(RECORDINGS / "reach.npz")
    n = 8
    rec = dataclasses.replace(rec, depth=rec.depth[:n], timestamps=rec.timestamps[:n], amplitude=None,
                              gt_joints=rec.gt_joints[:n])
    params = TrackerParams.from_dict(QUICK_START)
    # The default holds the root fixed in the climb after propagation (trunk_shift_m 0).
    variants = {"default": {}, "off": {"use": False}, "passes 3": {"climb_passes": 3},
                "root held": {"trunk_shift_m": 0.08}}
    report = run_association_bench(tmp_path, params, {"reach": rec}, variants)
    rows = report["recordings"][0]["rows"]
    assert rows, "the reach recording's first frames have detections the pose does not explain"
    summary = summarise(rows, list(variants))
    # The default, replayed, keeps exactly the pose the tracker kept, on every frame.
    assert summary["default"]["as_tracked"] == len(rows)
    assert summary["default"]["tried"] >= summary["default"]["accepted"] > 0
    # Detections unused: nothing tried, and the climb's pose as it is.
    assert summary["off"]["tried"] == 0 and summary["off"]["error_mm"] == summary["none"]["error_mm"]
    assert summary["off"]["as_tracked"] < len(rows)
    # A third climbing pass climbs more from the same propagated poses.
    assert summary["passes 3"]["hypotheses_per_frame"] > summary["default"]["hypotheses_per_frame"]
    # The root's moves with the limbs held join the limb's climb after propagation.
    assert TrackerParams().evidence.trunk_shift_m == 0.0
    assert summary["root held"]["hypotheses_per_frame"] > summary["default"]["hypotheses_per_frame"]
    saved = json.loads((tmp_path / "association.json").read_text())
    assert saved["recordings"][0]["summary"] == report["recordings"][0]["summary"]
    assert "| reach | passes 3 |" in (tmp_path / "association.md").read_text()


def test_a_recording_without_ground_truth_is_refused() -> None:
    rec = load_recording(RECORDINGS / "reach.npz")
    rec = dataclasses.replace(rec, gt_joints=None)
    with pytest.raises(ValueError, match="ground-truth"):
        replay(rec, TrackerParams(), {"default": variant_params(TrackerParams(), {})})


@pytest.mark.parametrize("text", ["noequals", "x=[1]", "x={bad json", "x={\"no_such\": 1}",
                                  "x={\"climb_passes\": 1.5}"])
def test_bad_variants_get_one_clear_error(text: str) -> None:
    with pytest.raises(UserError, match="--variant"):
        _variant(text)


def test_a_variant_changes_only_the_evidence_parameters_it_names() -> None:
    name, changes = _variant('passes3={"climb_passes": 3}')
    ep = variant_params(TrackerParams(), changes)
    assert name == "passes3" and ep.climb_passes == 3
    default = TrackerParams().evidence
    assert dataclasses.replace(ep, climb_passes=default.climb_passes) == default
