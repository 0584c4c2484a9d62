"""Checking where a command will write before it does its work, so that tracking or converting
for minutes does not end in an error about the output path."""

from __future__ import annotations

import tempfile
from pathlib import Path


def output_problem(path: Path, in_place: bool = False) -> str | None:
    """Why `path` cannot be written, as the end of a sentence, or None when it can.

    The folder is tested by creating (and at once removing) a temporary file in it, not by its
    permission bits, which do not stop root and say nothing of read-only mounts. `in_place`: the
    writer overwrites an existing file where it is instead of renaming a new one into place, so
    then the file itself must open for writing, and the folder need not take new files.
    """
    if path.is_dir():
        return "it is a folder; name a file in it"
    folder = path.parent
    if not folder.is_dir():
        nearest = next((p for p in (folder, *folder.parents) if p.exists()), None)
        if nearest is not None and not nearest.is_dir():
            return f"{nearest} is a file, not a folder"
        return f"the folder {folder} does not exist; create it first"
    if in_place and path.exists():
        if not path.is_file():
            return None  # a device or a pipe (/dev/stdout): opening it to test could block or consume
        try:
            with path.open("ab"):  # appending nothing: the file is left as it was
                pass
        except OSError as exc:
            return f"the file cannot be written to ({exc.strerror or exc})"
        return None
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"the folder {folder} cannot be written to ({exc.strerror or exc})"
    return None
