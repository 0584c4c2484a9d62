"""Shared helpers for the file-format tests."""

from pathlib import Path
from typing import Any


class LeavesAMark:
    """Unpickling this creates a file: proof, if it ever exists, that a loader unpickled."""

    def __init__(self, mark: Path) -> None:
        self.mark = mark

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.mark,))
