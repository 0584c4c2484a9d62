"""Kinect v1-like structured-light depth made from a rendered depth image (the detector's training).

A time-of-flight simulation (tracker.bench.synth) has mixed pixels at edges and range noise; a
structured-light camera has neither but errs its own way, which a detector trained on one alone
has not seen:

- depth from disparity: the projector sits `baseline_m` beside the camera and disparity is
  measured in steps of `step_px` at a focal length of `focal_px` (Kinect v1: 7.5 cm, 1/8 pixel at
  580 px on its 640x480 grid), so depth comes in steps of about 2.85e-3 z^2 m whatever the output
  resolution, after a little disparity noise;
- projector shadows: a surface beside a nearer one, on the side away from the projector, gets no
  pattern and so no depth;
- edges: the matching window straddles a depth step (a step in disparity: a slanted floor or
  wall is none, its disparity changes evenly), so pixels there lose their depth at random and
  silhouettes come out ragged;
- optionally person-segmented as the Kinect SDK's player mask gives it (UTD-MHAD): only pixels
  in front of the room's floor and wall keep their depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tracker.io.recording import Intrinsics


@dataclass(frozen=True)
class StructuredLight:
    """A Kinect v1-like camera's errors; lengths in metres, disparities in pixels of its
    `focal_px` grid."""

    baseline_m: float = 0.075
    focal_px: float = 580.0
    step_px: float = 0.125
    noise_px: float = 0.05
    projector_right: bool = True  # shadows fall on the left of nearer surfaces
    shadow_tolerance_px: float = 0.3
    edge_jump_px: float = 1.0  # a 3x3 neighbourhood spanning more disparity than this is an edge
    edge_loss: float = 0.4  # share of edge pixels that lose their depth
    dropout: float = 0.003
    max_range_m: float = 6.0


def projector_shadow(depth: np.ndarray, k: Intrinsics, light: StructuredLight) -> np.ndarray:
    """(H, W) bool: pixels whose surface the projector cannot see. With the projector at +x a
    point at column u is lit at projector column u - f b / z; a nearer surface to its right whose
    projector columns reach past it hides it (scanned per row as a running minimum)."""
    z = depth if light.projector_right else depth[:, ::-1]
    valid = z > 0
    u = np.arange(z.shape[1], dtype=np.float64)[None, :]
    with np.errstate(divide="ignore"):
        up = np.where(valid, u - k.fx * light.baseline_m / np.where(valid, z, 1.0), np.inf)
    right = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]  # min over this column and those right of it
    right = np.concatenate([right[:, 1:], np.full((z.shape[0], 1), np.inf)], axis=1)
    shadow = valid & (up > right + light.shadow_tolerance_px)
    return shadow if light.projector_right else shadow[:, ::-1]


def quantised(depth: np.ndarray, light: StructuredLight, rng: np.random.Generator) -> np.ndarray:
    """Depth through noisy, rounded disparity (0 stays 0)."""
    valid = depth > 0
    fb = light.focal_px * light.baseline_m
    disparity = fb / np.where(valid, depth, 1.0) + rng.normal(0.0, light.noise_px, depth.shape)
    steps = np.maximum(np.round(disparity / light.step_px), 1.0) * light.step_px
    return np.where(valid, fb / steps, 0.0)


def edge_pixels(depth: np.ndarray, light: StructuredLight) -> np.ndarray:
    """(H, W) bool: valid pixels whose 3x3 neighbourhood (holes counting as infinitely far) spans
    more than `edge_jump_px` of disparity."""
    valid = depth > 0
    disparity = np.where(valid, light.focal_px * light.baseline_m / np.where(valid, depth, 1.0), 0.0)
    disparity = disparity.astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    return valid & (cv2.dilate(disparity, kernel) - cv2.erode(disparity, kernel) > light.edge_jump_px)


def kinect_depth(depth: np.ndarray, k: Intrinsics, light: StructuredLight, rng: np.random.Generator,
                 background: np.ndarray | None = None) -> np.ndarray:
    """(H, W) clean z (metres, 0 = nothing) -> what a Kinect v1-like camera would give. With
    `background` (the room's floor and wall depth per pixel, 0 where none), only what lies 5 cm
    or more in front of it is kept: the person, segmented."""
    depth = np.asarray(depth, np.float64)
    out = np.where(depth > light.max_range_m, 0.0, depth)
    lost = projector_shadow(out, k, light)
    lost |= edge_pixels(out, light) & (rng.random(out.shape) < light.edge_loss)
    lost |= rng.random(out.shape) < light.dropout
    if background is not None:
        lost |= (background > 0) & (out > background - 0.05)
    return np.where(lost, 0.0, quantised(out, light, rng))
