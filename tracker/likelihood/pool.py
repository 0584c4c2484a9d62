"""GL renderers in several processes sharing each batch of hypotheses.

llvmpipe draws a batch's vertices on one thread, so one renderer leaves the other cores mostly
idle; a second GL context in another process, scoring half of every batch, roughly doubles the
hypotheses scored per second on two cores (docs/benchmarks.md, Speed). The helpers are
`python -m tracker.likelihood.pool FD` processes talking over a socket: the mesh and each frame's
observation go to all of them, and every batch of two or more hypotheses is cut into one chunk
per process, the first scored here while the others are scored there. A helper takes part once
it is up (a second or more while it imports and makes its GL context): until then this process
scores every batch, so the first frame's start does not wait for it.

A helper that dies or fails loses nothing: its chunk is scored here, a warning says so, and
the pool goes on without it.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from multiprocessing.connection import Connection

import numpy as np

from tracker.io.helper_process import end_helper, start_helper
from tracker.io.recording import Intrinsics
from tracker.likelihood.gl import GLDepthRenderer
from tracker.likelihood.render import DepthRenderer, ErrorModel
from tracker.model.skin import SkinnedMesh

log = logging.getLogger(__name__)
STOP_WAIT_S = 5.0
READY_WAIT_S = 60.0  # a helper not up by then (a hung GL start) is dropped


class _Helper:
    """One helper process and its end of the socket; `None` connection once it has failed."""

    def __init__(self, camera: Intrinsics, error_model: ErrorModel, batch: int, crop: bool) -> None:
        self.process, conn = start_helper("tracker.likelihood.pool")
        self.conn: Connection | None = conn
        self.ready = False
        self.started = time.monotonic()
        # The mesh and observation sent while the helper starts: only the latest of each counts,
        # and writing them would block until it reads.
        self.pending: dict[str, tuple] = {}
        self._write(("init", camera, error_model, batch, crop))

    def send(self, message: tuple) -> None:
        """Send now, or, before the helper is up, keep a mesh or observation for when it is."""
        if not self.ready and message[0] in ("mesh", "observation"):
            self.pending[message[0]] = message
        else:
            self._write(message)

    def _write(self, message: tuple) -> None:
        if self.conn is None:
            return
        try:
            self.conn.send(message)
        except OSError as exc:
            self.fail(f"could not be reached ({exc})")

    def receive(self) -> object | None:
        """The helper's next reply, or None if it has failed (and is now dropped)."""
        if self.conn is None:
            return None
        try:
            kind, value = self.conn.recv()
        except (EOFError, OSError) as exc:
            self.fail(f"stopped ({exc or 'connection closed'}; exit code {self.process.poll()})")
            return None
        if kind == "error":
            self.fail(f"failed: {value}")
            return None
        return value

    def is_ready(self) -> bool:
        """Whether the helper is up, without waiting; the state kept for it is sent once it is."""
        if self.ready or self.conn is None:
            return self.ready
        if not self.conn.poll(0):
            if time.monotonic() - self.started > READY_WAIT_S:
                self.fail(f"did not start within {READY_WAIT_S:.0f} s")
            return False
        self.ready = self.receive() == "ready"
        if self.ready:
            for kind in ("mesh", "observation"):
                if kind in self.pending:
                    self._write(self.pending.pop(kind))
        return self.ready

    def fail(self, why: str) -> None:
        log.warning("render helper process %s %s; its share is scored in this process",
                    self.process.pid, why)
        self.stop()

    def stop(self) -> None:
        conn, self.conn = self.conn, None
        end_helper(self.process, conn, STOP_WAIT_S)


class PooledRenderer(DepthRenderer):
    """A GLDepthRenderer here plus `processes - 1` helpers; the same scores, shared out."""

    def __init__(self, camera: Intrinsics, error_model: ErrorModel, batch: int = 256, crop: bool = True,
                 processes: int = 2) -> None:
        super().__init__(camera, error_model)
        if processes < 1:
            raise ValueError(f"processes must be at least 1, got {processes}")
        self.local = GLDepthRenderer(camera, error_model, batch=batch, crop=crop)
        self.helpers = [_Helper(camera, error_model, batch, crop) for _ in range(processes - 1)]
        self.helped = 0  # hypotheses the helpers scored

    def live_helpers(self) -> list[_Helper]:
        return [h for h in self.helpers if h.conn is not None]

    def wait_for_helpers(self, timeout_s: float = READY_WAIT_S) -> int:
        """Wait until every helper is up or dropped (at most `timeout_s`); how many are up."""
        end = time.monotonic() + timeout_s
        while any(not h.is_ready() for h in self.live_helpers()) and time.monotonic() < end:
            time.sleep(0.01)
        return sum(h.ready for h in self.live_helpers())

    def set_mesh(self, mesh: SkinnedMesh) -> None:
        super().set_mesh(mesh)
        self.local.set_mesh(mesh)
        for h in self.live_helpers():
            h.send(("mesh", mesh))

    def set_observation(self, subject_depth: np.ndarray, surface: np.ndarray | None = None) -> None:
        super().set_observation(subject_depth, surface)
        self.local.set_observation(subject_depth, surface)
        for h in self.live_helpers():
            h.send(("observation", self.observation, surface))

    def errors(self, skin_matrices: np.ndarray) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=True)
        return self._shared(m, ("errors",), self.local.errors)

    def errors_moving(self, skin_matrices: np.ndarray, base: np.ndarray,
                      moving: frozenset[int]) -> np.ndarray:
        m = self._checked(skin_matrices, need_observation=True)
        b = np.asarray(base, np.float32)
        return self._shared(m, ("moving", b, moving),
                            lambda chunk: self.local.errors_moving(chunk, b, moving))

    def _shared(self, m: np.ndarray, call: tuple,
                here: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Score the first chunk of m here and one chunk on each helper that is up."""
        helpers = [h for h in self.live_helpers() if h.is_ready()] if len(m) > 1 else []
        chunks = np.array_split(m, len(helpers) + 1)
        sent = []
        for h, chunk in zip(helpers, chunks[1:], strict=True):
            if len(chunk):
                h.send((call[0], chunk, *call[1:]))
                sent.append((h, chunk))
        parts = [here(chunks[0])]
        for h, chunk in sent:
            got = h.receive()
            if got is None:
                parts.append(here(chunk))
            else:
                parts.append(np.asarray(got, np.float64))
                self.helped += len(chunk)
        return np.concatenate(parts)

    def render_depth(self, skin_matrices: np.ndarray) -> np.ndarray:
        return self.local.render_depth(skin_matrices)

    def close(self) -> None:
        for h in self.helpers:
            h.stop()
        self.helpers = []
        self.local.close()


def _serve(fd: int) -> None:
    """A helper's loop: build the renderer from the first message, then answer calls."""
    conn = Connection(fd)
    renderer: GLDepthRenderer | None = None
    while True:
        try:
            message = conn.recv()
        except (EOFError, ConnectionResetError):
            break  # the parent closed its end, or was killed with a reply still unread
        kind = message[0]
        if kind == "stop":
            break
        try:
            if kind == "init":
                renderer = GLDepthRenderer(*message[1:3], batch=message[3], crop=message[4])
                conn.send(("ok", "ready"))
            elif kind == "mesh":
                renderer.set_mesh(message[1])
            elif kind == "observation":
                renderer.set_observation(message[1], message[2])
            elif kind == "errors":
                conn.send(("ok", renderer.errors(message[1])))
            elif kind == "moving":
                conn.send(("ok", renderer.errors_moving(*message[1:])))
        except (BrokenPipeError, ConnectionResetError):
            break  # the parent is gone (stopped or killed mid-call): nobody to answer
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which scores it instead
            try:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
            except OSError:
                pass  # the parent is gone as well
            break
    if renderer is not None:
        renderer.close()


if __name__ == "__main__":
    _serve(int(sys.argv[1]))
