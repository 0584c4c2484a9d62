"""Colour maps the debugger draws with: depth, signed residual, segmentation labels, scores, errors.

All return uint8 RGB so that viser sends them as they are (no float conversion per frame).
"""

from __future__ import annotations

import numpy as np

from tracker.observe.preprocess import BACKGROUND, FLOOR, INVALID, SUBJECT

# A perceptually ordered ramp (dark blue, teal, yellow-green, orange, dark red): near to far.
_RAMP = np.array(
    [[48, 18, 59], [40, 120, 220], [30, 200, 190], [160, 230, 60], [250, 180, 40], [220, 60, 20],
     [122, 4, 3]],
    dtype=np.float32,
)  # fmt: skip
_LUT = np.stack(
    [np.interp(np.linspace(0, 1, 256), np.linspace(0, 1, len(_RAMP)), _RAMP[:, c]) for c in range(3)],
    axis=1,
).astype(np.uint8)

# Index 0: no body and no subject (grey); 1..255: -T (blue) through 0 (white) to +T (red).
_DIVERGING = np.empty((256, 3), np.uint8)
_DIVERGING[0] = (110, 110, 110)
_DIVERGING[1:] = np.stack(
    [np.interp(np.arange(1, 256), [1, 128, 255], [b, w, r]) for b, w, r in zip((30, 80, 215), (235,) * 3,
                                                                                (215, 40, 30), strict=True)],
    axis=1,
).astype(np.uint8)

LABEL_COLOURS = np.zeros((256, 3), np.uint8)
LABEL_COLOURS[INVALID] = (0, 0, 0)
LABEL_COLOURS[BACKGROUND] = (150, 150, 160)
LABEL_COLOURS[FLOOR] = (90, 170, 90)
LABEL_COLOURS[SUBJECT] = (245, 130, 40)

CLASS_COLOURS = {"head": (235, 70, 200), "hand": (40, 200, 240), "foot": (250, 210, 40)}
"""Detection classes; anything else is drawn grey."""


def ramp(t: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (clipped; NaN counts as 0) -> (..., 3) uint8 from the ramp."""
    index = np.nan_to_num(np.clip(t, 0.0, 1.0) * 255.0).astype(np.uint8)
    return _LUT[index]


def depth_colours(z: np.ndarray, near: float, far: float) -> np.ndarray:
    """Finite depths in metres -> (..., 3) uint8, near dark blue to far red."""
    scale = np.float32(255.0 / max(far - near, 1e-6))
    index = np.clip((z - np.float32(near)) * scale, 0.0, 255.0).astype(np.uint8)
    return _LUT[index]


def residual_colours(residual: np.ndarray, truncation: float) -> np.ndarray:
    """Signed residuals (rendered - measured, metres) -> blue (body in front) / white / red
    (body behind or missing); NaN (no body, no subject) is grey."""
    index = np.clip(residual * np.float32(127.0 / max(truncation, 1e-6)) + np.float32(128.0), 0.0, 255.0)
    index = np.where(np.isnan(residual), np.float32(0.0), index).astype(np.uint8)
    return _DIVERGING[index]


CLOUD_LEVELS = 25  # odd: a residual of zero has a level of its own, the white one


def levels(values: np.ndarray, lo: float, hi: float, n: int = CLOUD_LEVELS) -> np.ndarray:
    """Values -> level 0..n-1 of n equal steps from lo to hi (clipped); NaN -> n. A point cloud is
    drawn as one cloud per level, each of one colour, so a frame re-sends points and never colours:
    the viewer compiles a new shader for every colour array it receives."""
    t = (np.asarray(values, np.float32) - np.float32(lo)) * np.float32(n / max(hi - lo, 1e-6))
    out = np.clip(np.nan_to_num(t, nan=0.0), 0, n - 1).astype(np.int16)
    out[np.isnan(values)] = n
    return out


def depth_palette(n: int = CLOUD_LEVELS) -> np.ndarray:
    """(n, 3) uint8: the depth ramp at the middle of each level."""
    return _LUT[((np.arange(n) + 0.5) * (256 / n)).astype(np.int64)]


def residual_palette(n: int = CLOUD_LEVELS) -> np.ndarray:
    """(n + 1, 3) uint8: the residual map at the middle of each level from -T to +T, then grey (NaN)."""
    middle = (np.arange(n) + 0.5) / n  # 0..1 over -T..+T
    return np.concatenate([_DIVERGING[1 + np.round(middle * 254).astype(np.int64)], _DIVERGING[:1]])


def label_colours(labels: np.ndarray) -> np.ndarray:
    """Preprocessing labels (uint8 codes) -> (..., 3) uint8."""
    return LABEL_COLOURS[labels]


def error_colours(error_m: np.ndarray, worst_m: float = 0.2) -> np.ndarray:
    """Per-joint errors in metres -> green (0) through yellow to red (worst_m or more)."""
    t = np.clip(np.nan_to_num(error_m, nan=worst_m) / worst_m, 0.0, 1.0)[..., None]
    green, yellow, red = (np.array(c, np.float32) for c in ((40, 200, 80), (240, 220, 40), (220, 40, 30)))
    out = np.where(t < 0.5, green + (yellow - green) * (2 * t), yellow + (red - yellow) * (2 * t - 1))
    return out.astype(np.uint8)


def confidence_colours(confidence: np.ndarray) -> np.ndarray:
    """Per-joint confidence 0..1 -> red (a guess) through yellow to green (seen and fitting)."""
    return error_colours(1.0 - np.asarray(confidence, np.float64), worst_m=1.0)


def score_colours(scores: np.ndarray) -> np.ndarray:
    """Scores -> colours by their place between the worst (dark blue) and best (red) of them."""
    scores = np.asarray(scores, np.float64)
    if scores.size == 0:
        return np.zeros((0, 3), np.uint8)
    lo, hi = float(np.min(scores)), float(np.max(scores))
    return ramp((scores - lo) / (hi - lo) if hi > lo else np.ones_like(scores))


def depth_image(depth: np.ndarray | None, shape: tuple[int, int], near: float, far: float) -> np.ndarray:
    """(H, W) depth in metres, 0 where none -> (H, W, 3) uint8 with black where no depth."""
    if depth is None:
        return np.zeros((*shape, 3), np.uint8)
    image = depth_colours(depth, near, far)
    image[~(depth > 0)] = 0
    return image


def resize_nearest(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """An image at another size, each output pixel the input pixel it falls in."""
    rows = (np.arange(shape[0]) * image.shape[0]) // shape[0]
    cols = (np.arange(shape[1]) * image.shape[1]) // shape[1]
    return image[rows[:, None], cols[None, :]]
