"""Draws static/overview.png: measured depth, best rendered pose and residual for each bundled
recording, from a short tracking run. `python scripts/make_figure.py [--frames N]`."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from tracker.io.recording import load_recording
from tracker.params import TrackerParams
from tracker.tracker import Tracker

REPO = Path(__file__).resolve().parents[1]


def colour_depth(z: np.ndarray, near: float = 1.5, far: float = 5.0) -> np.ndarray:
    t = np.clip((z - near) / (far - near), 0, 1)
    img = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[z <= 0] = 0
    return img


def colour_residual(res: np.ndarray, limit: float) -> np.ndarray:
    img = np.zeros(res.shape + (3,), np.uint8)
    ok = np.isfinite(res)
    t = np.clip(np.nan_to_num(res) / limit, -1, 1)
    img[..., 2] = np.where(ok & (t > 0), 255 * t, 0)  # body in front of / where no subject: red
    img[..., 0] = np.where(ok & (t < 0), -255 * t, 0)  # subject unexplained: blue
    img[..., 1] = np.where(ok, 255 * (1 - np.abs(t)) * 0.6, 0)
    return img


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    rows = []
    for name in ("walk", "jumps", "reach"):
        rec = load_recording(REPO / "recordings" / f"{name}.npz")
        tracker = Tracker(TrackerParams())
        for i in range(args.frames):
            result = tracker.step(rec.frame(i))
        tracker.close()
        frame = rec.frame(args.frames - 1)
        panels = [colour_depth(frame.depth), colour_depth(result.diagnostics.rendered),
                  colour_residual(result.diagnostics.residual, 0.1)]
        rows.append(np.hstack([cv2.resize(p, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
                               for p in panels]))
    out = REPO / "static" / "overview.png"
    cv2.imwrite(str(out), np.vstack(rows))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
