"""The parameter tree: JSON round trip, partial files, and one clear error per mistake."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from tracker.io.results import TrackResult, load_result, save_result
from tracker.params import InitParams, TrackerParams


def test_round_trip_and_partial_json() -> None:
    p = TrackerParams()
    assert TrackerParams.from_json(p.to_json()) == p
    q = TrackerParams.from_json('{"search": {"max_passes": 5}, "likelihood": {"window": 2}}')
    assert q.search.max_passes == 5 and q.likelihood.window == 2
    assert q.dynamics == p.dynamics  # untouched groups keep their defaults
    assert p.replace_path("dynamics.velocity_damping", 0.5).dynamics.velocity_damping == 0.5


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("{", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"serch": {}}', "unknown parameter 'serch'"),
        ('{"search": {"max_passes": 0}}', "search.max_passes = 0 is outside [1, 10]"),
        ('{"search": {"max_passes": 2.5}}', "whole number"),
        ('{"init": {"fit_body": 1}}', "true or false"),
        ('{"renderer": "vulkan"}', "must be one of gl, ref"),
        ('{"search": 3}', "group search must be an object"),
    ],
)
def test_mistakes_are_named(text: str, words: str) -> None:
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        TrackerParams.from_json(text)


def test_every_numeric_parameter_has_a_range_and_help() -> None:
    for group in (TrackerParams, *(type(getattr(TrackerParams(), n)) for n in
                                   ("likelihood", "dynamics", "search", "init", "evidence"))):
        for f in dataclasses.fields(group):
            if dataclasses.is_dataclass(f.default_factory if callable(f.default_factory) else None):
                continue
            meta = f.metadata
            assert meta.get("help"), f"{group.__name__}.{f.name} lacks help"
            if f.type in ("int", "float"):
                lo, hi = meta["range"]
                assert lo is not None and hi is not None and lo <= getattr(group(), f.name) <= hi


def test_json_that_would_crash_the_decoder_is_one_clear_error() -> None:
    for text in ("[" * 100_000, "1" * 5000):
        with pytest.raises(ValueError, match="parameters are not valid JSON"):
            TrackerParams.from_json(text)


def test_a_removed_parameter_is_refused_with_why_and_old_results_still_load(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"init.fit_frames was removed \(nothing read it.*delete it"):
        TrackerParams.from_json('{"init": {"fit_frames": 3}}')
    assert {f.name for f in dataclasses.fields(InitParams)}.isdisjoint({"fit_frames"})
    old = json.loads(TrackerParams().to_json())
    old["init"]["fit_frames"] = 3  # as results written before the removal record them
    path = tmp_path / "old.npz"
    result = TrackResult(joints=np.zeros((2, 16, 3)), frame_seconds=np.zeros(2), state=np.zeros((2, 45)),
                         log_likelihood=np.zeros(2), params=json.dumps(old))  # fmt: skip
    save_result(path, result)
    assert json.loads(load_result(path).params)["init"]["fit_frames"] == 3

