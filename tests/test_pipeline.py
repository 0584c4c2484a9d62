"""The next frame observed in a second process: the same observations as one at a time, and
nothing lost when that process fails."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from helpers import RECORDINGS, wait_until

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


class _Kept(pipeline._ObservingProcess):
    """The observing process, kept where the test can reach it, counting what came back."""

    started: list[_Kept] = []

    def __init__(self) -> None:
        super().__init__()
        self.received = 0
        _Kept.started.append(self)

    def receive(self) -> Observation | None:
        obs = super().receive()
        self.received += obs is not None
        return obs


@pytest.fixture()
def kept(monkeypatch: pytest.MonkeyPatch) -> list[_Kept]:
    _Kept.started = []
    monkeypatch.setattr(pipeline, "_ObservingProcess", _Kept)
    return _Kept.started


def test_observed_in_the_second_process_as_here(frames: list, one_at_a_time: list, kept: list) -> None:
    stream = pipeline.observations(iter(frames), PARAMS)
    got = [next(stream)]  # observed here while the process starts
    assert wait_until(kept[0].is_ready, 60)
    got += list(stream)
    assert kept[0].received == len(frames) - 2  # the second was sent before it was up
    assert len(got) == len(frames)
    for a, b in zip(got, one_at_a_time, strict=True):
        _same(a, b)


def test_a_short_recording_does_not_wait_for_the_process(frames: list, one_at_a_time: list,
                                                         kept: list) -> None:
    got = list(pipeline.observations(iter(frames[:3]), PARAMS))
    assert kept[0].received == 0  # all three observed here before it could be up
    for a, b in zip(got, one_at_a_time[:3], strict=True):
        _same(a, b)


def test_a_process_that_dies_loses_no_frame(frames: list, one_at_a_time: list, kept: list,
                                            caplog: pytest.LogCaptureFixture) -> None:
    stream = pipeline.observations(iter(frames), PARAMS)
    got = [next(stream)]
    helper = kept[0]
    assert wait_until(helper.is_ready, 60)
    got += [next(stream), next(stream)]  # the third came from the process, the fourth is sent
    assert helper.received == 1
    helper.process.kill()
    helper.process.wait()
    with caplog.at_level(logging.WARNING, logger="tracker.pipeline"):
        got += list(stream)
    assert "observed here" in caplog.text
    assert len(got) == len(frames)
    for a, b in zip(got, one_at_a_time, strict=True):
        _same(a, b)
