"""The next frame observed in a second process: the same observations as one at a time, and
nothing lost when that process fails."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from helpers import RECORDINGS

import tracker.pipeline as pipeline
from tracker.io.recording import load_recording
from tracker.observe.observation import Observation, observe
from tracker.params import TrackerParams

PARAMS = TrackerParams().replace_path("search.method", "icp")


@pytest.fixture(scope="module")
def frames() -> list:
    return list(load_recording(RECORDINGS / "walk.npz").first(6))


@pytest.fixture(scope="module")
def one_at_a_time(frames: list) -> list[Observation]:
    out, previous = [], None
    for frame in frames:
        out.append(observe(frame, PARAMS, previous))
        previous = out[-1].pre
    return out


def _same(a: Observation, b: Observation) -> None:
    assert a.frame.index == b.frame.index and a.subject == b.subject
    np.testing.assert_array_equal(a.pre.subject_mask, b.pre.subject_mask)
    np.testing.assert_array_equal(a.solver_view.points, b.solver_view.points)
    assert [d.position for d in a.detections] == [d.position for d in b.detections]


def test_observed_in_the_second_process_as_here(frames: list, one_at_a_time: list) -> None:
    got = list(pipeline.observations(iter(frames), PARAMS))
    assert len(got) == len(frames)
    for a, b in zip(got, one_at_a_time, strict=True):
        _same(a, b)


def test_a_process_that_dies_loses_no_frame(frames: list, one_at_a_time: list,
                                            monkeypatch: pytest.MonkeyPatch,
                                            caplog: pytest.LogCaptureFixture) -> None:
    started = []

    class Kept(pipeline._ObservingProcess):
        def __init__(self) -> None:
            super().__init__()
            started.append(self)

    monkeypatch.setattr(pipeline, "_ObservingProcess", Kept)
    stream = pipeline.observations(iter(frames), PARAMS)
    got = [next(stream), next(stream)]  # the second came from the process
    helper = started[0]
    helper.process.kill()
    helper.process.wait()
    with caplog.at_level(logging.WARNING, logger="tracker.pipeline"):
        got += list(stream)
    assert "observed here" in caplog.text
    assert len(got) == len(frames)
    for a, b in zip(got, one_at_a_time, strict=True):
        _same(a, b)
