"""`docs/benchmarks.md`, written by the bench commands: one section per benchmark, each stamped.

A benchmark's table is only worth quoting with the commit and the machine that produced it, so
every section holds its table, the command that made it, the commit (`+dirty` when tracked files
had uncommitted changes), the CPU, core count, Python version and date. Writing a section replaces
that section only; the rest of the file, and any text outside the sections, is kept as it was.

The file's path is a parameter everywhere: only the command line (`python -m tracker.bench`)
passes the tracked `docs/benchmarks.md`, so tests and scripts never change it by accident.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOCS_BENCHMARKS = REPO / "docs" / "benchmarks.md"  # the command line's default; nothing else uses it

TITLES: dict[str, str] = {
    "render": "Rendering: hypotheses per second",
    "track": "Tracking accuracy",
    "track-icp": "Tracking accuracy with the ICP solver",
    "compare-icp": "Model-based against combined, the ICP solver",
    "compare": "Model-based against combined",
    "compare-noise": "Model-based against combined, several noise renderings",
    "association": "Association, one frame at a time",
    "speed": "Speed: renderer variants, scaling, scoring calls, tracker configurations",
    "mesh": "Building the body meshes",
    "scenes": "Hard scenes",
    "quality": "Tracking quality: confidence, smoothing, left and right, camera set-ups",
    "kinect": "Real Kinect v1 sequences against Kinect's own skeleton",
    "detect-kinect": "Head, hand and foot detections on real Kinect v1 depth",
    "batch": "Tracking a dataset: recordings per minute with 1 and 2 Dask workers",
}
"""Section name -> heading; a name not listed is its own heading."""

HEADER = """# Benchmarks

Each section below is written by its bench command (`python -m tracker.bench NAME`, see
`python -m tracker.bench --help`; `--no-docs` leaves this file alone) and says which commit and
machine measured it. Rerunning a benchmark replaces its own section only.
"""


@dataclass(frozen=True)
class Stamp:
    """Where and when a table was measured."""

    commit: str  # short hash, with "+dirty" when tracked files had uncommitted changes
    cpu: str
    cores: int
    python: str
    date: str  # ISO date, UTC

    def line(self) -> str:
        return (f"Commit `{self.commit}`; {self.cpu}, {self.cores} cores; Python {self.python}; "
                f"{self.date}.")


def _git(repo: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True,
                              timeout=20, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def commit_label(repo: Path = REPO, ignore: Path | None = None) -> str:
    """`git rev-parse --short HEAD`, plus "+dirty" if tracked files differ from it.

    `ignore` (the benchmarks file being written) does not count: an earlier bench run's own
    section would otherwise mark every later run dirty.
    """
    commit = _git(repo, "rev-parse", "--short", "HEAD")
    if not commit:
        return "unknown (not a git checkout)"
    args = ["status", "--porcelain", "--untracked-files=no", "--", "."]
    if ignore is not None:
        try:
            args.append(f":(exclude){Path(ignore).resolve().relative_to(repo.resolve())}")
        except ValueError:
            pass  # outside the repository: nothing to leave out
    changes = _git(repo, *args)
    return commit + ("+dirty" if changes else "")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Hardware", "Processor") and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def current_stamp(repo: Path = REPO, ignore: Path | None = None) -> Stamp:
    """The stamp for a table measured now, in this checkout, on this machine."""
    return Stamp(commit=commit_label(repo, ignore), cpu=cpu_model(), cores=os.cpu_count() or 1,
                 python=platform.python_version(),
                 date=datetime.datetime.now(datetime.UTC).date().isoformat())


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"


def section_text(name: str, table: str, command: str, stamp: Stamp) -> str:
    """One section: markers, heading, the command, the stamp line, the table."""
    begin, end = _markers(name)
    return (f"{begin}\n## {TITLES.get(name, name)}\n\n    {command}\n\n{stamp.line()}\n\n"
            f"{table.strip()}\n{end}\n")


def write_section(path: Path, name: str, table: str, command: str, stamp: Stamp | None = None) -> None:
    """Write or replace section `name` of the benchmarks file at `path` (created if missing).

    Only the text between that section's markers changes; a new section goes at the end. The
    stamp defaults to this checkout and machine now.
    """
    if not re.fullmatch(r"[a-z0-9][a-z0-9_-]*", name):
        raise ValueError(f"section name {name!r}: use lower-case letters, digits, '-' and '_'")
    path = Path(path)
    stamp = stamp or current_stamp(ignore=path)
    text = path.read_text() if path.exists() else HEADER
    new = section_text(name, table, command, stamp)
    begin, end = _markers(name)
    found = re.search(re.escape(begin) + r".*?" + re.escape(end) + r"\n?", text, flags=re.S)
    if found:
        text = text[: found.start()] + new + text[found.end():]
    else:
        text = text.rstrip("\n") + "\n\n" + new
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)  # a reader never sees half a file


@dataclass(frozen=True)
class DocsTarget:
    """Where a benchmark run's tables go (the benchmarks file) and the command that ran it."""

    path: Path
    command: str

    def write(self, name: str, table: str) -> None:
        """Replace section `name` with `table`, stamped; prints where it went."""
        write_section(self.path, name, table, self.command)
        print(f"wrote section {name!r} of {self.path}")
