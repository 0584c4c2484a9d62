"""The tracker's working resolution: frames from a large sensor reduced by a whole factor.

Every stage's cost grows with the pixel count (preprocessing, detection, the rendered
likelihood), while the pose is in metres and needs no more pixels than the body covers on a
176x144 time-of-flight sensor. So a frame wider than `work_width` is reduced by the smallest
whole factor k that brings it within, each k x k block becoming one pixel: the block's lower
median measured depth (a value some pixel really saw, never a mix of a person and the wall
behind), 0 where none of its pixels has a return. The intrinsics follow, so that back-projected
points stay where they were.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tracker.io.recording import Frame, Intrinsics


def reduction_factor(width: int, work_width: int) -> int:
    """The smallest whole k with width / k <= work_width (1: the frame is used as it is)."""
    return max(1, math.ceil(width / max(work_width, 1)))


def reduced_intrinsics(k: Intrinsics, factor: int) -> Intrinsics:
    """The camera of the reduced image: pixel (u, v) is the centre of the block whose top-left
    pixel is (factor u, factor v) in the input."""
    s = float(factor)
    shift = (factor - 1) / 2.0
    return Intrinsics(k.fx / s, k.fy / s, (k.cx - shift) / s, (k.cy - shift) / s,
                      k.width // factor, k.height // factor)  # fmt: skip


def reduced_depth(depth: np.ndarray, factor: int) -> np.ndarray:
    """(H, W) metres -> (H // factor, W // factor): each block's lower median valid depth, 0 where
    it has none (rows and columns past the last whole block are dropped)."""
    h, w = depth.shape[0] // factor, depth.shape[1] // factor
    blocks = np.asarray(depth, np.float32)[: h * factor, : w * factor]
    blocks = blocks.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, factor * factor)
    valid = np.isfinite(blocks) & (blocks > 0)
    ordered = np.sort(np.where(valid, blocks, np.inf), axis=-1)
    count = valid.sum(axis=-1)
    pick = np.take_along_axis(ordered, np.maximum(count - 1, 0)[..., None] // 2, axis=-1)[..., 0]
    return np.where(count > 0, pick, 0.0).astype(np.float32)


def reduced_frame(frame: Frame, factor: int) -> Frame:
    """The frame at 1 / factor of its size, without its amplitude (nothing downstream reads it);
    itself when factor is 1."""
    if factor <= 1:
        return frame
    return replace(frame, depth=reduced_depth(frame.depth, factor),
                   intrinsics=reduced_intrinsics(frame.intrinsics, factor), amplitude=None)  # fmt: skip

