"""The timeline under the frame slider: what became of every frame, where the view is, how long
tracking has left, and whether the results still match the parameters.

A strip coloured per frame by status (tracking, automatic start, lost, no subject, not tracked
yet) with the shown frame marked, as HTML (viser draws it as given); the progress of tracking
with the time left, from the recent seconds per frame; and the frames tracked with parameters
other than the current ones, which the page offers to re-track.
"""

from __future__ import annotations

import numpy as np

from app.session import ResultStore, Stored

UNTRACKED = "not tracked yet"
STATUS_COLOURS = {
    "tracking": "#2a9d8f",
    "started": "#457b9d",
    "lost": "#e63946",
    "no_subject": "#adb5bd",
    UNTRACKED: "#e9ecef",
}
STATUS_NAMES = {"tracking": "tracked", "started": "automatic start", "lost": "lost", "no_subject": "nobody",
                UNTRACKED: UNTRACKED}  # fmt: skip
HELP = "keys: **space** play/pause · **← →** step · **Home / End** first / last frame"


def statuses(store: ResultStore, n_frames: int) -> list[str]:
    """The status of every frame: the stored estimate's, or UNTRACKED."""
    out = [UNTRACKED] * n_frames
    for s in store.items():
        out[s.result.estimate.index] = s.result.estimate.status
    return out


def runs(values: list[str]) -> list[tuple[str, int, int]]:
    """(value, first, end) for each run of equal neighbours."""
    out: list[tuple[str, int, int]] = []
    for i, v in enumerate(values):
        if out and out[-1][0] == v:
            out[-1] = (v, out[-1][1], i + 1)
        else:
            out.append((v, i, i + 1))
    return out


STRIP_BINS = 400  # at most this many stretches of the strip: it is re-sent with every frame
SEVERITY = ("lost", "no_subject", UNTRACKED, "started", "tracking")  # what a stretch shows first


def binned(status: list[str], bins: int = STRIP_BINS) -> list[str]:
    """`status` in at most `bins` stretches of equal length, each the most severe status in it,
    so that one lost frame in a long recording still shows."""
    if len(status) <= bins:
        return status
    edges = np.linspace(0, len(status), bins + 1).astype(int)
    rank = {v: i for i, v in enumerate(SEVERITY)}
    return [min(status[a:b], key=lambda v: rank.get(v, 0))
            for a, b in zip(edges[:-1], edges[1:], strict=True)]  # fmt: skip


def strip_html(status: list[str], shown: int) -> str:
    """A bar coloured per frame by status with a mark on the shown frame, and its legend."""
    n = max(len(status), 1)
    bins = binned(status)
    scale = 100 / max(len(bins), 1)
    stops = ", ".join(f"{STATUS_COLOURS.get(v, '#888')} {scale * a:.3f}% {scale * b:.3f}%"
                      for v, a, b in runs(bins))  # fmt: skip
    cursor = 100 * (shown + 0.5) / n
    present = [v for v in STATUS_COLOURS if v in status]
    legend = " ".join(
        f'<span style="white-space:nowrap"><span style="display:inline-block;width:0.8em;height:0.8em;'
        f'background:{STATUS_COLOURS[v]};vertical-align:middle"></span> {STATUS_NAMES[v]}</span>'
        for v in present
    )
    return (
        f'<div title="frame {shown}" style="position:relative;height:12px;margin:2px 0;border-radius:2px;'
        f'background:linear-gradient(to right, {stops})">'
        f'<div data-frame="{shown}" style="position:absolute;left:calc({cursor:.3f}% - 1px);top:-3px;'
        f'width:2px;height:18px;background:#111"></div></div>'
        f'<div style="font-size:0.75em;opacity:0.8">{legend}</div>'
    )


def seconds_per_frame(items: list[Stored], recent: int = 10) -> float | None:
    """The mean tracking time of the latest frames that were not automatic starts (None: none yet)."""
    times = [s.seconds for s in items if s.result.estimate.status != "started"][-recent:]
    return float(np.mean(times)) if times else None


def duration(seconds: float) -> str:
    """'45 s', '3 min 20 s', '1 h 05 min'."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


def progress(items: list[Stored], n_frames: int, busy: int | None, starting: bool) -> tuple[float, str]:
    """Percent of frames tracked and a line saying what the worker does and how long is left."""
    done = len(items)
    percent = 100.0 * done / max(n_frames, 1)
    if done == n_frames:
        return percent, f"all {n_frames} frames tracked"
    if starting:
        return percent, (f"**starting**: the automatic start is looking for the person's pose in frame "
                         f"{busy} (about a minute on a CPU)")  # fmt: skip
    per = seconds_per_frame(items)
    left = "" if per is None else f" · {per:.2f} s/frame · about {duration(per * (n_frames - done))} left"
    doing = "idle" if busy is None else f"tracking frame {busy}"
    return percent, f"tracked {done}/{n_frames} ({doing}){left}"


def stale_frames(items: list[Stored], params: object) -> list[int]:
    """Frames whose stored result was tracked with other parameters than `params`."""
    return [s.result.estimate.index for s in items if s.params != params]
