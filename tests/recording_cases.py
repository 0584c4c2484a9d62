"""Small recordings, whole and broken in the ways the contract forbids, for loader and CLI tests.

`broken_recordings()` draws one variant per part of the file (in the order the loader checks
them), so a test knows both whether the file is valid and which part its error must name.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

T, H, W = 4, 6, 8
NAMES = ("pelvis", "head", "left_wrist")  # a subset, not in vocabulary order
REQUIRED = ("depth", "intrinsics", "timestamps", "meta")


def good_arrays() -> dict[str, Any]:
    """Arrays of a small valid recording with every optional key, as np.savez takes them."""
    rng = np.random.default_rng(0)
    return {
        "depth": rng.integers(0, 5000, (T, H, W)).astype(np.uint16),
        "intrinsics": np.array([10.0, 11.0, 3.5, 2.5]),
        "timestamps": np.arange(T) / 30.0,
        "meta": np.array(json.dumps({"sensor": "SR4000", "fps": 30, "source": "test"})),
        "amplitude": rng.integers(0, 60000, (T, H, W)).astype(np.uint16),
        "gt_joints": rng.normal(size=(T, len(NAMES), 3)).astype(np.float32),
        "gt_joint_names": np.array(NAMES),
    }


def write_raw(path: Path, **changes: Any) -> Path:
    """Write good_arrays() with `changes` applied (None deletes a key), bypassing any checks."""
    arrays = good_arrays()
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(path, **arrays)
    return path


def _meta(**fields: Any) -> np.ndarray:
    return np.array(json.dumps({"sensor": "a", "fps": 25, "source": "b", **fields}))


_GT = good_arrays()["gt_joints"]

# part -> [(what, changes to good_arrays(), a phrase its error message must contain, or None
# for a valid variant)]; parts in the order the loader checks them, each named by a word that
# every error about it contains.
Variant = tuple[str, dict[str, Any], str | None]
VARIANTS: dict[str, list[Variant]] = {
    "depth": [
        ("uint16", {}, None),
        ("big-endian uint16", {"depth": np.full((T, H, W), 2500, ">u2")}, None),
        ("float32 metres", {"depth": np.full((T, H, W), 2.5, np.float32)}, "uint16"),
        ("int32 beyond 16 bits", {"depth": np.full((T, H, W), 70_000, np.int32)}, "65535"),
        ("negative int16", {"depth": np.full((T, H, W), -5, np.int16)}, "65535"),
        ("int64 in range", {"depth": np.full((T, H, W), 2500, np.int64)}, "uint16"),
        ("bool", {"depth": np.ones((T, H, W), bool)}, "uint16"),
        ("one image", {"depth": np.zeros((H, W), np.uint16)}, "(T, H, W)"),
        ("4-d", {"depth": np.zeros((T, H, W, 1), np.uint16)}, "(T, H, W)"),
        ("no frames", {"depth": np.zeros((0, H, W), np.uint16)}, "0 frames"),
        ("no pixels", {"depth": np.zeros((T, 0, W), np.uint16)}, "0x8 pixels"),
        ("missing", {"depth": None}, "depth"),
    ],
    "intrinsics": [
        ("valid", {}, None),
        ("off-centre principal point", {"intrinsics": np.array([500.0, 500.0, -40.0, 900.0])}, None),
        ("nan fx", {"intrinsics": np.array([np.nan, 11.0, 3.5, 2.5])}, "intrinsics"),
        ("inf cy", {"intrinsics": np.array([10.0, 11.0, 3.5, np.inf])}, "intrinsics"),
        ("zero fy", {"intrinsics": np.array([10.0, 0.0, 3.5, 2.5])}, "intrinsics"),
        ("negative fx", {"intrinsics": np.array([-10.0, 11.0, 3.5, 2.5])}, "intrinsics"),
        ("three numbers", {"intrinsics": np.array([10.0, 11.0, 3.5])}, "intrinsics"),
        ("a 2x2 matrix", {"intrinsics": np.eye(2)}, "intrinsics"),
        ("float32", {"intrinsics": np.array([10.0, 11.0, 3.5, 2.5], np.float32)}, "intrinsics"),
        ("int64", {"intrinsics": np.array([10, 11, 3, 2])}, "intrinsics"),
        ("text", {"intrinsics": np.array(["10", "11", "3.5", "2.5"])}, "intrinsics"),
        ("missing", {"intrinsics": None}, "intrinsics"),
    ],
    "timestamps": [
        ("valid", {}, None),
        ("repeated", {"timestamps": np.array([0.0, 0.1, 0.1, 0.2])}, "frame 2 (t=0.1 s) does not come"),
        ("backwards", {"timestamps": np.array([0.0, 0.2, 0.1, 0.3])}, "strictly increasing"),
        ("nan", {"timestamps": np.array([0.0, np.nan, 0.2, 0.3])}, "not finite"),
        ("inf", {"timestamps": np.array([0.0, 0.1, 0.2, np.inf])}, "not finite"),
        ("too few", {"timestamps": np.array([0.0, 0.1])}, "2 entries for 4 frames"),
        ("integer", {"timestamps": np.arange(T)}, "float64"),
        ("2-d", {"timestamps": (np.arange(T) / 30.0)[:, None]}, "(T,)"),
        ("missing", {"timestamps": None}, "timestamps"),
    ],
    "meta": [
        ("valid", {}, None),
        ("fps not a number", {"meta": _meta(fps=None)}, None),
        ("free-form fields", {"meta": _meta(room={"wall_m": 4.6}, notes=["a", "b"])}, None),
        ("not JSON", {"meta": np.array("{sensor: SR4000")}, "not valid JSON"),
        ("a JSON list", {"meta": np.array("[1, 2]")}, "not an object"),
        ("lacks fps", {"meta": np.array('{"sensor": "a", "source": "b"}')}, "lacks fps"),
        ("bytes", {"meta": np.array(b'{"sensor": "a", "fps": 25, "source": "b"}')}, "unicode"),
        ("a number", {"meta": np.array(3.0)}, "unicode"),
        ("1-d", {"meta": np.array(["{}", "{}"])}, "0-d"),
        ("nested 100,000 deep", {"meta": np.array("[" * 100_000 + "]" * 100_000)}, "nested too deeply"),
        ("a 5,000-digit integer", {"meta": np.array('{"fps": ' + "7" * 5000 + "}")}, "not valid JSON"),
        ("missing", {"meta": None}, "meta"),
    ],
    "amplitude": [
        ("absent", {"amplitude": None}, None),
        ("valid", {}, None),
        ("wrong shape", {"amplitude": np.zeros((T, H, W + 1), np.uint16)}, "'amplitude' is (4, 6, 9)"),
        ("float32", {"amplitude": np.zeros((T, H, W), np.float32)}, "uint16"),
        ("int32 beyond 16 bits", {"amplitude": np.full((T, H, W), 1 << 20, np.int32)}, "65535"),
    ],
    "gt_joint": [
        ("absent", {"gt_joints": None, "gt_joint_names": None}, None),
        ("valid", {}, None),
        ("all unknown (NaN)", {"gt_joints": np.full((T, len(NAMES), 3), np.nan, np.float32)}, None),
        ("joints without names", {"gt_joint_names": None}, "must come together"),
        ("names without joints", {"gt_joints": None}, "must come together"),
        ("fewer names than joints", {"gt_joint_names": np.array(["head", "neck"])}, "2 names"),
        ("unknown name", {"gt_joint_names": np.array(["head", "nose", "neck"])}, "nose"),
        ("a joint twice", {"gt_joint_names": np.array(["head", "head", "neck"])}, "twice"),
        ("infinite", {"gt_joints": np.where(np.isfinite(_GT), np.inf, _GT).astype(np.float32)}, "infinite"),
        ("float64", {"gt_joints": _GT.astype(np.float64)}, "float32"),
        ("one frame too many", {"gt_joints": np.zeros((T + 1, len(NAMES), 3), np.float32)}, "for 4 frames"),
    ],
    "extra": [
        ("none", {}, None),
        ("numeric and text keys", {"markers": np.zeros((T, 5, 3)), "notes": np.array("hello")}, None),
    ],
}


def broken_recordings() -> st.SearchStrategy[tuple[dict[str, Any], str | None]]:
    """(changes for write_raw, the word its error must contain or None when the file is valid).

    The loader first lists every missing required key, then reports the first part (in
    VARIANTS order) that is wrong, so the expected word follows from the draws alone.
    """

    def combine(draws: dict[str, Variant]) -> tuple[dict[str, Any], str | None]:
        changes: dict[str, Any] = {}
        for _, change, _ in draws.values():
            changes.update(change)
        missing = [key for key in REQUIRED if key in changes and changes[key] is None]
        if missing:
            return changes, f"the required key(s) {', '.join(missing)} are missing"
        wrong = [part for part in VARIANTS if draws[part][2] is not None]
        return changes, wrong[0] if wrong else None

    def either(variants: list[Variant]) -> st.SearchStrategy[Variant]:
        """Half good, half bad, so that wholly good files (and single faults) come up often."""
        good = [v for v in variants if v[2] is None]
        bad = [v for v in variants if v[2] is not None]
        return st.one_of(*(st.sampled_from(vs) for vs in (good, bad) if vs))

    parts = {part: either(variants) for part, variants in VARIANTS.items()}
    return st.fixed_dictionaries(parts).map(combine)
