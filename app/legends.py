"""Legends for every colour map the debugger draws with, built from the maps themselves
(app.colours), so a legend cannot drift from what it explains.

One HTML block: a gradient bar with its ends named for each continuous map (depth, residual,
joint confidence, hypothesis score, joint error) and swatches for each set of classes
(segmentation, detection class and outcome).
"""

from __future__ import annotations

import numpy as np

from app import colours
from tracker.observe.preprocess import BACKGROUND, FLOOR, INVALID, SUBJECT

STOPS = 9  # samples of a continuous map in its gradient


def _hex(rgb: np.ndarray | tuple[int, int, int]) -> str:
    r, g, b = (int(c) for c in rgb)
    return f"#{r:02x}{g:02x}{b:02x}"


def gradient(title: str, rgb: np.ndarray, low: str, high: str, middle: str = "") -> str:
    """A titled bar through `rgb` (K, 3) from left to right with its ends (and middle) named."""
    stops = ", ".join(_hex(c) for c in rgb)
    ends = f"<span>{low}</span><span>{middle}</span><span>{high}</span>"
    bar = f'<div style="height:8px;border-radius:2px;background:linear-gradient(to right, {stops})"></div>'
    names = f'<div style="display:flex;justify-content:space-between;opacity:0.8">{ends}</div>'
    return f'<div style="margin:3px 0"><b>{title}</b>{bar}{names}</div>'


def swatches(title: str, entries: list[tuple[str, tuple[int, int, int]]]) -> str:
    """A titled row of named colour squares."""
    items = " ".join(
        f'<span style="white-space:nowrap"><span style="display:inline-block;width:0.8em;height:0.8em;'
        f'background:{_hex(rgb)};vertical-align:middle;border:1px solid #0003"></span> {name}</span>'
        for name, rgb in entries
    )
    return f'<div style="margin:3px 0"><b>{title}</b><br>{items}</div>'


def legend_html(truncation_m: float) -> str:
    """Every colour map in use, with the residual's scale at the likelihood's truncation."""
    t = np.linspace(0.0, 1.0, STOPS)
    mm = truncation_m * 1000.0
    label = colours.LABEL_COLOURS
    none = tuple(colours.residual_colours(np.float32([np.nan]), 1.0)[0])
    parts = [
        gradient("depth (cloud, measured and rendered images)",
                 colours.depth_colours(0.5 + 4.5 * t, 0.5, 5.0), "0.5 m", "5 m", "near → far"),
        gradient("residual: rendered - measured (cloud, residual image)",
                 colours.residual_colours(((t - 0.5) * 2 * truncation_m).astype(np.float32), truncation_m),
                 f"-{mm:.0f} mm body in front", f"+{mm:.0f} mm body behind / missing", "0"),
        swatches("", [("no body / no subject", none)]),
        swatches("segmentation (cloud)", [("no depth", label[INVALID]), ("background", label[BACKGROUND]),
                                          ("floor", label[FLOOR]), ("subject", label[SUBJECT])]),
        gradient("joint confidence (skeleton, joints on the images)", colours.confidence_colours(t),
                 "0: a guess", "1: seen and fitting"),
        gradient("hypothesis score (hypotheses)", colours.score_colours(t), "worst of the frame",
                 "best of the frame"),
        swatches("detection class (spheres, rings on the images; solid / big: accepted, faint: pruned "
                 "or rejected)", [(k, v) for k, v in colours.CLASS_COLOURS.items()]),
        gradient("joint error against ground truth (ground truth joints)", colours.error_colours(0.2 * t),
                 "0 mm", "200 mm or more"),
    ]  # fmt: skip
    return f'<div style="font-size:0.75em;line-height:1.3">{"".join(parts)}</div>'
