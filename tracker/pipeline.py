"""Observing the next frame in a second process while this one is tracked.

Preprocessing and detection (tracker.observe.observation) take about a quarter of a tracked frame and
need no pose, so on two or more cores they can run beside the search: a frame costs about the
longer of the two halves, not their sum. A thread does not do it (most of either half holds the
interpreter lock: measured no faster); a process does. The process keeps the last frame's
preprocessing, so only frames go to it and observations come back (about 1 MB each).

Frames are observed here until the process is up (its imports take a second or two), so a short
recording never waits for it; the first frame sent to it carries the last preprocessing made
here. If the process fails, the frames it had not observed are observed here, from the last
observation that came back: the results are the same either way. `python -m tracker.pipeline
FD` is the process's side.
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
import time
from collections.abc import Iterator
from multiprocessing.connection import Connection

from tracker.io.helper_process import end_helper, start_helper
from tracker.io.recording import Frame
from tracker.observe.observation import Observation, observe
from tracker.observe.preprocess import Preprocessed
from tracker.params import TrackerParams

log = logging.getLogger(__name__)
REPLY_WAIT_S = 60.0  # an observation not back by then (a hung process): observed here instead
STOP_WAIT_S = 5.0


class _ObservingProcess:
    """The helper process; sends go through a thread so that a send never waits for it."""

    def __init__(self) -> None:
        self.process, conn = start_helper("tracker.pipeline")
        self.conn: Connection | None = conn
        self.outbox: queue.Queue[tuple | None] = queue.Queue()
        self.sender = threading.Thread(target=self._send_all, name="observe-send", daemon=True)
        self.sender.start()
        self.ready = False
        self.started = time.monotonic()

    def is_ready(self) -> bool:
        """Whether the process is up and taking frames, without waiting for it."""
        if self.conn is None:
            return False
        if self.ready:
            return True
        try:
            if not self.conn.poll(0):
                if time.monotonic() - self.started > REPLY_WAIT_S:
                    self.fail(f"did not start within {REPLY_WAIT_S:.0f} s")
                return False
            self.ready = self.conn.recv() == ("ready", None)
        except (EOFError, OSError) as exc:
            self.fail(f"stopped while starting ({exc or 'connection closed'})")
        return self.ready

    def _send_all(self) -> None:
        while (message := self.outbox.get()) is not None:
            try:
                if self.conn is not None:
                    self.conn.send(message)
            except (OSError, ValueError):
                return  # the process is gone; receive() reports it

    def send(self, frame: Frame, params: TrackerParams, previous: Preprocessed | None) -> None:
        self.outbox.put(("observe", frame, params, previous))

    def receive(self) -> Observation | None:
        """The next observation, or None once the process has failed (it is then stopped)."""
        if self.conn is None:
            return None
        try:
            if not self.conn.poll(REPLY_WAIT_S):
                return self.fail(f"no observation within {REPLY_WAIT_S:.0f} s")
            kind, value = self.conn.recv()
        except (EOFError, OSError) as exc:
            return self.fail(f"stopped ({exc or 'connection closed'}; exit code {self.process.poll()})")
        return value if kind == "ok" else self.fail(f"failed: {value}")

    def fail(self, why: str) -> None:
        log.warning("the observing process %s %s; frames are observed here", self.process.pid, why)
        self.stop()

    def stop(self) -> None:
        self.outbox.put(None)  # the frames queued before go first
        self.sender.join(STOP_WAIT_S)
        conn, self.conn = self.conn, None
        end_helper(self.process, conn, STOP_WAIT_S)


def observations(frames: Iterator[Frame], params: TrackerParams) -> Iterator[Observation]:
    """Each frame's observation in order, the next one made in the observing process while the
    consumer works on this one. `params` is read as each frame is sent."""
    first = next(frames, None)
    if first is None:
        return
    helper = _ObservingProcess()
    handed = False  # whether the process has the preprocessing to carry on from

    def send(frame: Frame | None, last: Observation) -> tuple[Frame, bool] | None:
        """The next frame, and whether it went to the process (else it is observed here)."""
        nonlocal handed
        if frame is None:
            return None
        if not helper.is_ready():
            handed = False
            return frame, False
        helper.send(frame, params, None if handed else last.pre)
        handed = True
        return frame, True

    try:
        last = observe(first, params, None)
        pending = send(next(frames, None), last)
        yield last
        while pending is not None:
            frame, sent = pending
            obs = helper.receive() if sent else None
            last = obs if obs is not None else observe(frame, params, last.pre)
            pending = send(next(frames, None), last)
            yield last
    finally:
        if helper.conn is not None:
            helper.stop()


def _serve(fd: int) -> None:
    """The process's loop: observe each frame sent, carrying on from the one before."""
    conn = Connection(fd)
    previous: Preprocessed | None = None
    try:
        conn.send(("ready", None))
    except OSError:
        return
    while True:
        try:
            message = conn.recv()
        except (EOFError, ConnectionResetError):
            break  # the parent closed its end, or is gone
        if message[0] == "stop":
            break
        _, frame, params, handed = message
        try:
            obs = observe(frame, params, handed if handed is not None else previous)
            previous = obs.pre
            conn.send(("ok", obs))
        except (BrokenPipeError, ConnectionResetError):
            break
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which observes it instead
            try:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
            except OSError:
                pass
            break


if __name__ == "__main__":
    _serve(int(sys.argv[1]))
