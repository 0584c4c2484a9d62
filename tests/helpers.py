"""Helpers more than one test module needs."""

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


class LeavesAMark:
    """Unpickling this creates a file: proof, if it ever exists, that a loader unpickled."""

    def __init__(self, mark: Path) -> None:
        self.mark = mark

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.mark,))


def wait_until(condition: Callable[[], object], timeout: float = 60.0) -> bool:
    """Poll `condition` every 50 ms until it holds (True) or `timeout` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True
