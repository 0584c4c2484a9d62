"""What more than one test module imports: where things are, the usual cameras, small helpers.

Fixtures live in conftest.py; this module holds the plain names and functions they and the tests
share. Data from outside the repository (the BVH clips) is found through TOFMOCAP_SHARED, by
default the `shared` folder beside the repository; tests that need it skip where it is missing.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.bench import save_first_frames
from app.session import Session
from tracker.bench.synth import SensorModel
from tracker.io.recording import Intrinsics, Recording, load_recording, save_recording

REPO = Path(__file__).resolve().parents[1]
RECORDINGS = REPO / "recordings"  # the bundled recordings (walk, reach, jumps)
DATA = Path(__file__).resolve().parent / "data"  # small files only the tests use
SHARED = Path(os.environ.get("TOFMOCAP_SHARED") or REPO.parent / "shared")
MOTION_DIR = Path(os.environ.get("MOTION_DIR") or SHARED / "motion")

SENSOR = SensorModel()  # the simulated SR4000 at 176 x 144
FX, FY, CX, CY = SENSOR.intrinsics()
INTR = Intrinsics(FX, FY, CX, CY, SENSOR.width, SENSOR.height)
RENDER_CAMERA = Intrinsics(220.0, 220.0, 87.5, 71.5, 176, 144)  # 43.6 degrees horizontal field of view


class LeavesAMark:
    """Unpickling this creates a file: proof, if it ever exists, that a loader unpickled."""

    def __init__(self, mark: Path) -> None:
        self.mark = mark

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.mark,))


def wait_until(condition: Callable[[], object], timeout: float = 60.0) -> bool:
    """Poll `condition` every 50 ms until it holds (True) or `timeout` seconds pass (False).

    The timeout only stops a test that would otherwise hang; no test asserts how long it took."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def flat_recording(path: Path, frames: int, fps: float, start: float = 0.0, sensor: str = "x",
                   **extras: Any) -> Path:
    """A recording of `frames` 2 x 2 frames at 1 mm, for tests that need only its length and clock."""
    save_recording(path, np.ones((frames, 2, 2), np.uint16), (1.0, 1.0, 0.5, 0.5),
                   start + np.arange(frames) / fps, {"sensor": sensor, "fps": fps, "source": "test"},
                   **extras)  # fmt: skip
    return path


def first_frames(name: str, n: int, folder: Path) -> Recording:
    """The first `n` frames of a bundled recording, saved in `folder` and loaded back."""
    whole = load_recording(RECORDINGS / f"{name}.npz")
    return load_recording(save_first_frames(whole, n, folder / f"{name}.npz"))


def copied_session(session: Session, start: bool = False) -> Session:
    """A session holding another one's results (with a worker of its own only if `start`)."""
    return Session(session.recording, session.params, start=start, results=session.store.items())
