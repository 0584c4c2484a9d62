"""What one scoring call costs and how many a tracked frame makes: the floor under frames/s.

A call scores one batch of hypotheses. On llvmpipe its time is close to a line in the batch's
size: a fixed part (uniforms, the draw and error-pass set-up, the readback that waits for the
rasteriser) and a part per hypothesis (its triangles and pixels). The search's calls depend on
one another (each grid waits for the one before), so a frame takes at least its number of
calls times the fixed part, however cheap each hypothesis is made.
"""

from __future__ import annotations

import numpy as np

from tracker.io.recording import Recording
from tracker.params import TrackerParams
from tracker.tracker import Tracker

CALL_SIZES = (1, 4, 16, 48)  # batch sizes whose call times the cost line is fitted to


def call_pattern(recording: Recording, params: TrackerParams) -> dict:
    """Scoring calls and hypotheses per tracked frame (automatic starts, the first and any
    after a loss, left out), median over the recording's frames, with the median search time."""
    tracker = Tracker(params)
    calls, hypotheses, seconds = [], [], []
    try:
        for frame in recording:
            was = tracker.likelihood
            before = (was.calls, was.evaluated) if was is not None else (0, 0)
            result = tracker.step(frame)
            lik = tracker.likelihood
            if lik is None or result.estimate.status in ("started", "no_subject"):
                continue
            if lik is not was:  # made anew this frame: its counts are this frame's
                before = (0, 0)
            calls.append(lik.calls - before[0])
            hypotheses.append(lik.evaluated - before[1])
            seconds.append(result.diagnostics.timings["search"])
    finally:
        tracker.close()
    if not calls:
        raise ValueError("no tracked frame after the start: give a recording of at least 2 "
                         "frames with a subject")
    return {"frames": len(calls), "calls_per_frame": float(np.median(calls)),
            "hypotheses_per_frame": float(np.median(hypotheses)),
            "hypotheses_per_call": float(np.sum(hypotheses) / np.sum(calls)),
            "search_ms": round(1000.0 * float(np.median(seconds)), 1)}


def floor_ms(costs: list[dict], pattern: dict) -> float:
    """The search time a frame cannot go below: its calls times the smallest fixed cost."""
    return pattern["calls_per_frame"] * min(c["fixed_ms"] for c in costs)


def markdown(costs: list[dict], pattern: dict) -> str:
    lines = ["| move (176 x 144, one process) | fixed ms per call | ms per hypothesis | "
             + " | ".join(f"call of {n}" for n in CALL_SIZES) + " |",
             "| --- | ---: | ---: | " + " | ".join("---:" for _ in CALL_SIZES) + " |"]
    lines += [f"| {c['move']} | {c['fixed_ms']:.2f} | {c['per_hypothesis_ms']:.3f} | "
              + " | ".join(f"{c['call_ms'][str(n)]:.2f}" for n in CALL_SIZES) + " |" for c in costs]
    lines += ["", f"Tracked frames ({pattern['frames']}, median): {pattern['calls_per_frame']:.0f} calls, "
              f"{pattern['hypotheses_per_frame']:.0f} hypotheses "
              f"({pattern['hypotheses_per_call']:.1f} per call), "
              f"search {pattern['search_ms']:.0f} ms; calls x smallest fixed cost = "
              f"{floor_ms(costs, pattern):.0f} ms (25 frames/s leaves 40 ms for the whole frame)."]
    return "\n".join(lines) + "\n"
