"""Result files of `python -m tracker track` (shared/CONTRACT.md section 3): checking, saving, loading.

A TrackResult is checked when it is made, so one in hand always matches the contract. Every way
a result file can be wrong raises `ResultError` with one sentence that names the file, says what
is wrong and what to do, so the command line can print it instead of a traceback.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from tracker.io.npzfile import decode_json, describe, mismatch, read_npz, write_npz_atomic
from tracker.io.recording import JOINT_NAMES
from tracker.model.shape import BodyShape

CONTRACT_KEYS: tuple[str, ...] = (
    "joints", "joint_names", "frame_seconds", "state", "log_likelihood", "params",
)  # fmt: skip
"""The keys every result file holds; any other key in a file is an extra array."""

_PLAIN_KINDS = "biufcUS"  # dtypes that numpy saves and loads without pickling


class ResultError(ValueError):
    """A result file (or the arrays given to make a TrackResult) breaks the contract."""


class _ContractError(Exception):
    """What is wrong and what to do, before the caller says which file or object it concerns."""

    def __init__(self, problem: str, fix: str) -> None:
        super().__init__(f"{problem}; {fix}")


@dataclass(frozen=True, eq=False)
class TrackResult:
    """What the tracker estimated for every frame of one recording.

    joints: (T, 16, 3) float32 metres, camera frame, JOINT_NAMES order, NaN where the tracker
    has no estimate; frame_seconds: (T,) float64 wall-clock seconds spent per frame; state:
    (T, D) float32 pose state; log_likelihood: (T,) float32; params: JSON object text of every
    parameter used; extras: further arrays (e.g. `confidence` (T,), `lost` (T,) bool) saved
    under their own keys. Float-like inputs are cast to these dtypes.
    """

    joints: np.ndarray
    frame_seconds: np.ndarray
    state: np.ndarray
    log_likelihood: np.ndarray
    params: str
    joint_names: tuple[str, ...] = JOINT_NAMES
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            checked = _checked({f.name: getattr(self, f.name) for f in fields(self)}, strict=False)
        except _ContractError as problem:
            raise ResultError(f"Invalid track result: {problem}.") from None
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return int(self.joints.shape[0])


def result_shape(result: TrackResult) -> BodyShape:
    """The body measurements the result was tracked with (its `body_shape` extra)."""
    if "body_shape" not in result.extras:
        raise ResultError(
            "The result has no 'body_shape' (the fitted body's measurements); track the "
            "recording again with this version to write one."
        )
    try:
        return BodyShape.from_json(str(result.extras["body_shape"][()]))
    except (ValueError, TypeError) as exc:
        raise ResultError(f"The result's 'body_shape' is not valid body measurements ({exc}).") from None


def save_result(path: str | os.PathLike[str], result: TrackResult) -> None:
    """Write `result` to `path` exactly (no suffix added), loadable with allow_pickle=False.

    The arrays are checked again (they may have been changed in place since the result was
    made), then written next to the final name and renamed into place, so a crash, a full disk
    or Ctrl-C leaves either the old file or the complete new one, never a partial file.
    """
    path = Path(path)
    where = f"Cannot save result '{path}'"
    try:
        checked = _checked({f.name: getattr(result, f.name) for f in fields(result)}, strict=False)
    except _ContractError as problem:
        raise ResultError(f"{where}: {problem}.") from None
    arrays: dict[str, np.ndarray] = {
        "joints": checked["joints"],
        "joint_names": np.asarray(checked["joint_names"], dtype=np.str_),
        "frame_seconds": checked["frame_seconds"],
        "state": checked["state"],
        "log_likelihood": checked["log_likelihood"],
        "params": np.array(checked["params"], dtype=np.str_),
        **checked["extras"],
    }

    write_npz_atomic(path, arrays, where, ResultError)


def load_result(path: str | os.PathLike[str]) -> TrackResult:
    """Read and check a result file; its arrays are loaded eagerly and read-only."""
    path = Path(path)
    where = f"Result '{path}'"
    arrays = read_npz(path, where, ResultError, None, "run track again")
    missing = [key for key in CONTRACT_KEYS if key not in arrays]
    if missing:
        raise ResultError(
            f"{where}: the required key(s) {', '.join(missing)} are missing; a result holds "
            f"{', '.join(CONTRACT_KEYS)} (see the result format)."
        )
    for value in arrays.values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    values = {key: arrays.pop(key) for key in CONTRACT_KEYS}
    try:
        checked = _checked({**values, "extras": arrays}, strict=True)
    except _ContractError as problem:
        raise ResultError(f"{where}: {problem}.") from None
    return TrackResult(**checked)


def _checked(values: Mapping[str, Any], strict: bool) -> dict[str, Any]:
    """The TrackResult fields in `values`, checked; strict (files) refuses dtypes it would cast.

    joint_names comes back as a tuple and params as str, whichever form they came in.
    """

    def expect(key: str, dtype: type[np.generic], ndim: int, shape_text: str, fix: str) -> Any:
        """The array under `key` if its dtype (any byte order) and rank are right."""
        value, want = values[key], np.dtype(dtype)
        if not strict:
            try:
                value = np.asarray(value)
            except (TypeError, ValueError) as exc:
                raise _ContractError(f"'{key}' is not an array ({exc})", fix) from None
            if want.kind == "f" and value.dtype.kind in "fiu":
                value = value.astype(want, copy=False)
        problem = mismatch(value, dtype, ndim, shape_text)
        if problem:
            raise _ContractError(f"'{key}' {problem}", fix)
        return value

    joints = expect(
        "joints", np.float32, 3, "(T, 16, 3)",
        "store metres as float32 in joint-vocabulary order, NaN where there is no estimate",
    )  # fmt: skip
    n_frames = joints.shape[0]
    if joints.shape[1:] != (len(JOINT_NAMES), 3):
        raise _ContractError(
            f"'joints' is {joints.shape} but must be (T, {len(JOINT_NAMES)}, 3)",
            "store one position per vocabulary joint per frame",
        )
    if n_frames == 0:
        raise _ContractError("'joints' holds 0 frames", "a result needs one row per recording frame")
    if np.any(np.isinf(joints)):
        raise _ContractError("'joints' holds infinite values", "store NaN where there is no estimate")

    names = expect("joint_names", np.str_, 1, "(16,)", "store the joint vocabulary")
    joint_names = tuple(str(n) for n in names)
    if joint_names != JOINT_NAMES:
        raise _ContractError(
            "'joint_names' must be the joint vocabulary in its order "
            f"({', '.join(JOINT_NAMES)}) but is ({', '.join(joint_names)})",
            "store tracker.io.recording.JOINT_NAMES and the joints in that order",
        )

    def per_frame(key: str, dtype: type[np.generic], ndim: int, shape_text: str, fix: str) -> Any:
        value = expect(key, dtype, ndim, shape_text, fix)
        if value.shape[0] != n_frames:
            raise _ContractError(
                f"'{key}' has {value.shape[0]} rows but 'joints' has {n_frames} frames",
                "store one row per frame",
            )
        return value

    frame_seconds = per_frame(
        "frame_seconds", np.float64, 1, "(T,)", "store each frame's wall-clock seconds"
    )
    if not np.all(np.isfinite(frame_seconds) & (frame_seconds >= 0)):
        bad = int(np.flatnonzero(~(np.isfinite(frame_seconds) & (frame_seconds >= 0)))[0])
        raise _ContractError(
            f"'frame_seconds' is {frame_seconds[bad]} at frame {bad}",
            "store the seconds (finite, not negative) the tracker spent on each frame",
        )
    state = per_frame("state", np.float32, 2, "(T, D)", "store the pose state per frame")
    log_likelihood = per_frame(
        "log_likelihood", np.float32, 1, "(T,)", "store the final log-likelihood per frame"
    )

    if strict:
        params = str(expect("params", np.str_, 0, "0-d string", "store json.dumps(params)")[()])
    elif isinstance(values["params"], str):
        params = values["params"]
    else:
        raise _ContractError(
            f"'params' must be a JSON string but is {type(values['params']).__name__}",
            "pass json.dumps(params)",
        )
    try:
        decoded = decode_json(params)
    except ValueError as exc:
        raise _ContractError(f"'params' is not valid JSON ({exc})", "store json.dumps of a dict") from None
    if not isinstance(decoded, dict):
        raise _ContractError(f"'params' is JSON {type(decoded).__name__}, not an object", "store a dict")

    extras: dict[str, np.ndarray] = {}
    if not isinstance(values["extras"], Mapping):
        raise _ContractError(
            f"extras must be a dict but is {type(values['extras']).__name__}",
            "pass a dict of name to array",
        )
    for key, value in values["extras"].items():
        if not isinstance(key, str) or not key.isidentifier() or key in CONTRACT_KEYS:
            raise _ContractError(
                f"extra key {key!r} is not a plain name or clashes with a contract key",
                "name extra arrays like Python identifiers other than "
                f"{', '.join(CONTRACT_KEYS)}",
            )
        array = value if strict else np.asarray(value)
        if not isinstance(array, np.ndarray) or array.dtype.kind not in _PLAIN_KINDS:
            raise _ContractError(
                f"extra '{key}' is {describe(array)}, not a numeric, bool or string array",
                "store only arrays that numpy saves without pickling",
            )
        extras[key] = array

    return {
        "joints": joints,
        "frame_seconds": frame_seconds,
        "state": state,
        "log_likelihood": log_likelihood,
        "params": params,
        "joint_names": joint_names,
        "extras": extras,
    }
