"""One recording being tracked: the recording, a worker thread running the tracker, the results.

The tracker takes seconds per frame on a CPU, so it never runs on a thread the page waits on: a
worker owns the Tracker (and with it the OpenGL context, which belongs to the thread that made
it), tracks frames in order and puts each FrameResult into a ResultStore. Playback only reads
the store. Parameter changes reach the worker between two frames; "re-track from here" drops
the stored results from a frame on and resumes from the stored result before it.

The joints the page shows are the tracker's, smoothed causally as `smoothing` says (as they would
be live), while the tracker goes on from its own raw estimate; an export smooths the raw joints
the same way (tracker.result.ResultWriter).
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from tracker.io.recording import Recording
from tracker.params import TrackerParams
from tracker.result import FrameResult
from tracker.smoothing import JointSmoother
from tracker.tracker import Tracker

WORKER_NICENESS = 5


@dataclass(frozen=True, eq=False)
class Stored:
    """A frame's result, the wall-clock seconds the tracker spent on it, the parameters used and
    the (16, 3) joints shown: the estimate's, smoothed causally by `params.smoothing`."""

    result: FrameResult
    seconds: float
    params: TrackerParams
    joints: np.ndarray


class ResultStore:
    """Per-frame results, shared between the worker (writes) and playback (reads).

    `version` grows with every change, so a reader can tell cheaply whether to redraw.
    """

    def __init__(self, n_frames: int) -> None:
        self.n_frames = n_frames
        self._lock = threading.Lock()
        self._items: dict[int, Stored] = {}
        self.version = 0

    def get(self, index: int) -> Stored | None:
        with self._lock:
            return self._items.get(index)

    def put(self, stored: Stored) -> None:
        with self._lock:
            self._items[stored.result.estimate.index] = stored
            self.version += 1

    def drop_from(self, index: int) -> None:
        """Forget the results of frame `index` and every later one."""
        with self._lock:
            for i in [i for i in self._items if i >= index]:
                del self._items[i]
            self.version += 1

    def drop_before(self, index: int) -> None:
        """Forget the results of every frame before `index` (a live view keeps the recent ones)."""
        with self._lock:
            for i in [i for i in self._items if i < index]:
                del self._items[i]
            self.version += 1

    def items(self) -> list[Stored]:
        """A snapshot of every stored result, in frame order."""
        with self._lock:
            return [self._items[i] for i in sorted(self._items)]

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def __contains__(self, index: int) -> bool:
        with self._lock:
            return index in self._items


class Session:
    """A recording, its result store and the worker that fills it.

    Thread-safe: `set_params`, `retrack_from` and `close` may be called from any thread.
    """

    def __init__(self, recording: Recording, params: TrackerParams | None = None, start: bool = True,
                 results: Iterable[Stored] = ()) -> None:  # fmt: skip
        """`results`: frames already tracked (e.g. by another session); tracking goes on from the
        first frame without one."""
        self.recording = recording
        self.store = ResultStore(len(recording))
        for stored in results:
            self.store.put(stored)
        self._params = params or TrackerParams()
        self._cond = threading.Condition()
        self._next = next((i for i in range(len(recording)) if i not in self.store), len(recording))
        self._restart: int | None = None
        self._stop = False
        self._tracker: Tracker | None = None
        self._smoother: JointSmoother | None = None  # the shown joints', with the tracker
        self.error: str | None = None
        self.busy_index: int | None = None  # the frame the worker is tracking now
        self.starting = False  # whether that frame is an automatic start (nothing before it to go on)
        self._thread = threading.Thread(target=self._run, name="tracker-worker", daemon=True)
        if start:
            self.start()

    # --- control (any thread) ------------------------------------------------------------

    def start(self) -> None:
        """Start the worker (once)."""
        self._thread.start()

    @property
    def params(self) -> TrackerParams:
        """The settings the next tracked frame will use."""
        return self._params

    def tracker_params(self) -> TrackerParams | None:
        """The settings the worker's tracker holds now (None before its first frame)."""
        tracker = self._tracker
        return None if tracker is None else tracker.params

    def set_params(self, params: TrackerParams) -> None:
        """Apply new settings to the running tracker from its next frame on."""
        with self._cond:
            self._params = params
            self._cond.notify_all()

    def retrack_from(self, index: int) -> None:
        """Drop the results from `index` on and track again from there with the current settings."""
        if not 0 <= index < len(self.recording):
            raise IndexError(f"frame {index} is outside this recording's {len(self.recording)} frames")
        with self._cond:
            reached = self._next if self._restart is None else min(self._next, self._restart)
            index = min(index, reached)  # never skip frames the worker has not tracked
            self._restart = index
            self.store.drop_from(index)
            self._cond.notify_all()

    @property
    def finished(self) -> bool:
        """Every frame has a stored result."""
        return len(self.store) == len(self.recording)

    def wait_for(self, count: int, timeout: float) -> bool:
        """Block until `count` frames are stored (for scripts and tests); False on timeout or error."""
        deadline = time.monotonic() + timeout
        while len(self.store) < count:
            if self.error is not None or time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def close(self, timeout: float = 30.0) -> None:
        """Stop the worker after its current frame and release the tracker."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)

    # --- worker ---------------------------------------------------------------------------

    def _run(self) -> None:
        try:  # tracking yields the CPU to serving the page (Linux sets niceness per thread)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICENESS)
        except (AttributeError, OSError):
            pass
        try:
            self._loop()
        except Exception as exc:  # shown on the page; the traceback goes to the console
            traceback.print_exc()
            self.error = f"tracking stopped: {type(exc).__name__}: {exc}"
        finally:
            if self._tracker is not None:
                self._tracker.close()
                self._tracker = None

    def _loop(self) -> None:
        n = len(self.recording)
        while True:
            with self._cond:
                while not self._stop and self._restart is None and self._next >= n and (
                    self._tracker is None or self._tracker.params == self._params
                ):
                    self._cond.wait()
                if self._stop:
                    return
                if self._restart is not None:
                    self._next, self._restart = self._restart, None
                    self._smoother = None
                    if self._tracker is not None:
                        self._tracker.close()
                        self._tracker = None
                index, params = self._next, self._params
            if self._tracker is None:
                self._tracker = self._resumed_tracker(index, params)
                self.starting = index < n and (index == 0 or self.store.get(index - 1) is None)
            elif self._tracker.params != params:
                self._tracker.set_params(params)
            if self._smoother is None or self._smoother.strength != params.smoothing:
                self._smoother = self._resumed_smoother(index, params.smoothing)
            if index >= n:
                continue
            self.busy_index = index
            t0 = time.perf_counter()
            result = self._tracker.step(self.recording.frame(index))
            seconds = time.perf_counter() - t0
            self.busy_index, self.starting = None, False
            joints = self._smoother.update(result.estimate.joints, result.estimate.time)
            with self._cond:
                if self._restart is None and not self._stop:
                    self.store.put(Stored(result, seconds, params, joints))
                    self._next = index + 1

    def _resumed_tracker(self, index: int, params: TrackerParams) -> Tracker:
        """A tracker that continues from the stored results of the frames before `index`; a fresh
        one (automatic start) when there are none."""
        before = self.store.get(index - 1) if index > 0 else None
        if before is None:
            return Tracker(params)
        earlier = self.store.get(index - 2) if index > 1 else None
        return Tracker.resume(params, before.result, None if earlier is None else earlier.result)

    def _resumed_smoother(self, index: int, strength: float) -> JointSmoother:
        """A smoother that has seen the stored raw joints of the frames before `index`, as if it
        had smoothed them at `strength` (a new strength applies from the next frame tracked)."""
        smoother = JointSmoother(strength)
        for stored in self.store.items():
            if stored.result.estimate.index < index:
                smoother.update(stored.result.estimate.joints, stored.result.estimate.time)
        return smoother
