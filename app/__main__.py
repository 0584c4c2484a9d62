"""`python -m app [RECORDING] [--host 127.0.0.1] [--port 8080]`: serve a recording in the browser.

Shows the depth point cloud of each frame (coloured by depth) and the ground-truth skeleton
when the recording has one, with play/pause and a frame slider.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_RECORDING = REPO / "recordings" / "walk.npz"

# Bones of the contract's joint vocabulary, as index pairs, for drawing skeletons.
BONES = (
    (0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (5, 6), (1, 7), (7, 8), (8, 9),
    (3, 10), (10, 11), (11, 12), (3, 13), (13, 14), (14, 15),
)
# Camera frame (y down, z forward) -> viewer frame (z up) so the scene stands upright.
CAMERA_TO_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def depth_colors(z: np.ndarray, near: float, far: float) -> np.ndarray:
    """Blue (near) to orange (far) colours for depths in metres -> N x 3 uint8."""
    t = np.clip((z - near) / max(far - near, 1e-6), 0.0, 1.0)[:, None]
    nearc, farc = np.array([40, 110, 255.0]), np.array([255, 150, 40.0])
    return (nearc * (1 - t) + farc * t).astype(np.uint8)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m app", description=__doc__)
    p.add_argument("recording", nargs="?", default=str(DEFAULT_RECORDING))
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: loopback only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--fps", type=float, default=None, help="playback rate (default: the recording's)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from tracker.recording import RecordingError, load_recording

    try:
        rec = load_recording(args.recording)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import viser

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    server.scene.set_up_direction("+z")
    print(f"serving {args.recording} at http://{args.host}:{server.get_port()}", flush=True)

    n = len(rec)
    playing = server.gui.add_checkbox("Play", initial_value=True)
    slider = server.gui.add_slider("Frame", min=0, max=n - 1, step=1, initial_value=0)
    cloud = None
    skeleton = None

    def show(i: int) -> None:
        nonlocal cloud, skeleton
        frame = rec.frame(i)
        pts = frame.intrinsics.backproject(frame.depth)[frame.depth > 0] @ CAMERA_TO_VIEW.T
        colors = depth_colors(frame.depth[frame.depth > 0], 0.5, 5.0)
        with server.atomic():
            if cloud is None:
                cloud = server.scene.add_point_cloud(
                    "/depth", pts, colors, point_size=0.012, precision="float32"
                )
            else:
                cloud.points, cloud.colors = pts, colors
            if frame.gt_joints is not None:
                j = frame.gt_joints @ CAMERA_TO_VIEW.T
                seg = np.stack([j[[a for a, _ in BONES]], j[[b for _, b in BONES]]], axis=1)
                ok = np.isfinite(seg).all(axis=(1, 2))
                if skeleton is None:
                    skeleton = server.scene.add_line_segments(
                        "/ground_truth", seg[ok], (40, 220, 90), thickness=0.02
                    )
                else:
                    skeleton.points = seg[ok]

    lock = threading.Lock()

    @slider.on_update
    def _(_event: object) -> None:
        with lock:
            show(int(slider.value))

    show(0)
    period = 1.0 / (args.fps or rec.fps)
    try:
        while True:
            time.sleep(period)
            if playing.value:
                slider.value = (int(slider.value) + 1) % n
    except KeyboardInterrupt:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
