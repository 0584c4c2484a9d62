"""A batch's progress over recordings and frames: two bars on a terminal, else a plain line at
most every few seconds (as `track` does), and one line per recording finished or failed.

Frame counts arrive from the workers as events on the client's own thread, recordings from the
main thread; a lock keeps the two from drawing at once.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, TextIO

from tracker.io.text import significant

PROGRESS_INTERVAL_S = 5.0  # without a terminal: at most one progress line this often


class BatchProgress:
    """Counts of recordings and frames done; `frames` and `finished` may come from any thread."""

    def __init__(self, recordings: int, quiet: bool, lines: bool = True,
                 stream: TextIO | None = None) -> None:
        """quiet: no progress; lines: a line per recording all the same (failures always)."""
        self.stream = stream or sys.stderr
        self.quiet, self.lines, self.recordings = quiet, lines, recordings
        self.done_recordings = self.done_frames = self.total_frames = 0
        self.started: set[str] = set()
        self.closed = False  # events can arrive after the last recording: they are dropped
        self.lock = threading.Lock()
        self.start = self.last = time.monotonic()
        self.bars: tuple[Any, Any] | None = None
        if not quiet and self.stream.isatty():
            from tqdm import tqdm

            self.bars = (tqdm(total=recordings, unit="rec", desc="recordings", file=self.stream, position=0),
                         tqdm(total=0, unit="frame", desc="frames", file=self.stream, position=1))

    def frames(self, name: str, frames: int, total: int) -> None:
        """`frames` more frames of recording `name` (of `total` frames) are tracked."""
        with self.lock:
            if self.closed:
                return
            if name not in self.started:
                self.started.add(name)
                self.total_frames += total
                if self.bars is not None:
                    self.bars[1].total = self.total_frames
                    self.bars[1].refresh()
            self.done_frames += frames
            if self.bars is not None:
                self.bars[1].update(frames)
            else:
                self._line()

    def finished(self, line: str, failed: bool) -> None:
        """One recording is done (or failed): its line, to stdout (failures to stderr)."""
        out = sys.stderr if failed else sys.stdout
        with self.lock:
            self.done_recordings += 1
            if self.bars is not None:
                self.bars[0].update(1)
                if self.lines or failed:
                    self.bars[0].write(line, file=out)
                return
            if self.lines or failed:
                print(line, file=out, flush=True)
            self._line()

    def close(self) -> None:
        with self.lock:
            self.closed = True
            if self.bars is not None:
                for bar in self.bars:
                    bar.close()
                self.bars = None

    def _line(self) -> None:
        now = time.monotonic()
        if self.quiet or now - self.last < PROGRESS_INTERVAL_S:
            return
        self.last = now
        rate = self.done_frames / max(now - self.start, 1e-9)
        print(f"recordings {self.done_recordings}/{self.recordings}, frames {self.done_frames}/"
              f"{self.total_frames} of those started, {significant(rate, 2)} frames/s",
              file=self.stream, flush=True)  # fmt: skip
