"""The recordings a batch tracks: found in the sources named on the command line, each given its
name in the output folder, and recognised as already tracked (same input, same parameters) so
that a stopped batch resumes where it stopped.

A source is a recording (`.npz`), a file or folder `convert` reads, or a folder searched for
them (sub-folders included, names starting with "." left out, and the output folder too). The
input's identity is its files' total size, newest modification time and SHA-256: where size and
time are unchanged the hash is not read again; where they changed (a copy, a `touch`) the hash
decides, so only a changed input is tracked again.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tracker.batch import BatchError
from tracker.io.formats import FormatError
from tracker.io.npzfile import decode_json, read_npz
from tracker.io.results import ResultError
from tracker.params import TrackerParams

RESULT_SUFFIX = ".result.npz"
"""A recording's result in the output folder: NAME.result.npz (what `track` writes, plus the
batch's two extras)."""
CONVERTED_SUFFIX = ".recording.npz"
"""A converted source's recording, kept beside its result: NAME.recording.npz."""
INPUT_KEY, SUMMARY_KEY = "batch_input", "batch_summary"
"""The result extras (0-d JSON strings) saying what was tracked and the figures of the summary."""
EXECUTION_PARAMS = ("render_processes", "pipelined")
"""Parameters that say how the work is spread over cores, not what is computed: a batch run
with other workers picks its own, and they do not make a recording's result stale."""

_SUFFIX_FORMATS = ((RESULT_SUFFIX, None), (".npz", "recording"), (".cal.bin", "stanford-tof"),
                   (".bin", "stanford-eval"), ("_depth.mat", "utd-mhad"))  # fmt: skip
"""How a file found in a searched folder is read, by the end of its name (first match wins);
None: not an input (a result, the skeleton half of a UTD-MHAD pair, anything else)."""


@dataclass(frozen=True)
class Job:
    """One recording to track: `name` (posix, relative: "walk", "s1/a1_s1_t1") places its files in
    the output folder; `fmt` is "recording" for a recording file, else convert's format name."""

    name: str
    source: Path
    fmt: str

    def result_path(self, out_dir: Path) -> Path:
        return out_dir / f"{self.name}{RESULT_SUFFIX}"

    def recording_path(self, out_dir: Path) -> Path:
        """The recording that is tracked: the source itself, or where its conversion goes."""
        return self.source if self.fmt == "recording" else out_dir / f"{self.name}{CONVERTED_SUFFIX}"


def find_jobs(sources: Sequence[str | Path], out_dir: Path) -> list[Job]:
    """Every recording in `sources`, in the order given (a folder's in name order).

    Raises BatchError for a source that does not exist, a file of no known format, two
    recordings that would write the same result, or sources that hold no recording at all.
    """
    skip = out_dir.resolve()
    jobs: list[Job] = []
    for src in map(Path, sources):
        if not src.exists():
            raise BatchError(f"{src} does not exist; check the path.")
        if src.is_dir() and not _is_png_folder(src):
            jobs += [Job(str(path.relative_to(src).parent / _stem(path, fmt)), path, fmt)
                     for path, fmt in _search(src, skip)]  # fmt: skip
        else:
            fmt = "png" if src.is_dir() else (_format_of(src) or _explicit_format(src))
            jobs.append(Job(_stem(src, fmt), src, fmt))
    if not jobs:
        raise BatchError(f"no recordings found in {', '.join(map(str, sources))}; pass .npz "
                              "recordings, folders of them or files that `convert` reads.")
    seen: dict[str, Job] = {}
    for job in jobs:
        if job.name in seen:
            raise BatchError(
                f"{seen[job.name].source} and {job.source} would both write {job.name}{RESULT_SUFFIX}; "
                "rename one or track them in separate batches.")
        seen[job.name] = job
    return jobs


def _search(folder: Path, skip: Path) -> Iterator[tuple[Path, str]]:
    """The recordings under `folder` and their formats, in name order; `skip` is left out."""
    try:
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise BatchError(f"cannot read the folder {folder} ({exc.strerror or exc}); check it.") from None
    for path in entries:
        if path.name.startswith(".") or path.resolve() == skip:
            continue
        if path.name.endswith(CONVERTED_SUFFIX) and path.parent.resolve() == skip:
            continue  # an earlier run's conversion, where the output folder is the source folder
        if path.is_dir():
            yield from [(path, "png")] if _is_png_folder(path) else _search(path, skip)
        elif (fmt := _format_of(path)) is not None:
            yield path, fmt


def _is_png_folder(folder: Path) -> bool:
    """A folder `convert` reads as one recording: depth PNGs, or a TUM-style depth.txt listing."""
    return (folder / "depth.txt").is_file() or any(folder.glob("*.png"))


def _format_of(path: Path) -> str | None:
    return next((fmt for suffix, fmt in _SUFFIX_FORMATS if path.name.endswith(suffix)), None)


def _explicit_format(path: Path) -> str:
    """The format of a file named on the command line, as `convert` would take it."""
    from tracker.io.formats.convert import detect_format

    try:
        return detect_format(path)
    except FormatError as exc:
        raise BatchError(str(exc).replace("pass --format", "convert it first, or name it")) from None


def _stem(path: Path, fmt: str) -> str:
    """The recording's name: the file name without the ending that says its format."""
    for suffix in (RESULT_SUFFIX, ".npz", ".cal.bin", ".bin", "_depth.mat", ".mat"):
        if fmt != "png" and path.name.endswith(suffix) and len(path.name) > len(suffix):
            return path.name[: -len(suffix)]
    return path.name


def input_files(job: Job) -> list[Path]:
    """The files tracking `job` reads: the source, a PNG folder's files (and a depth.txt in its
    parent, which convert reads too), a UTD-MHAD depth file's skeleton file."""
    if job.fmt == "png":
        files = sorted(p for p in job.source.iterdir() if p.is_file() and not p.name.startswith("."))
        parent_list = job.source.parent / "depth.txt"
        return files + ([parent_list] if parent_list.is_file() else [])
    if job.fmt == "utd-mhad":
        from tracker.io.formats.utd_mhad import skeleton_path

        skeleton = skeleton_path(job.source)
        return [job.source] + ([skeleton] if skeleton is not None else [])
    return [job.source]


def file_stats(job: Job) -> dict[str, int]:
    """The input's total size in bytes and its newest modification time in nanoseconds."""
    stats = [p.stat() for p in input_files(job)]
    return {"size": sum(s.st_size for s in stats), "mtime_ns": max(s.st_mtime_ns for s in stats)}


def content_hash(job: Job) -> str:
    """SHA-256 over the input files' names and contents."""
    digest = hashlib.sha256()
    for path in input_files(job):
        digest.update(path.name.encode() + b"\0")
        with path.open("rb") as fh:
            digest.update(hashlib.file_digest(fh, "sha256").digest())
    return digest.hexdigest()


def params_hash(params: TrackerParams, camera: str) -> str:
    """SHA-256 of what decides a result: every parameter but EXECUTION_PARAMS, and `--camera`."""
    values: dict[str, Any] = {k: v for k, v in params.to_dict().items() if k not in EXECUTION_PARAMS}
    text = json.dumps({"params": values, "camera": camera}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def input_identity(job: Job, params_sha256: str) -> dict[str, Any]:
    """What a result records of its input (INPUT_KEY), read before the input is tracked."""
    return {"source": str(job.source), "format": job.fmt, **file_stats(job),
            "sha256": content_hash(job), "params_sha256": params_sha256}  # fmt: skip


def done_summary(job: Job, out_dir: Path, params_sha256: str) -> dict[str, Any] | None:
    """The summary row stored in `job`'s result when that result was tracked from the same input
    with the same parameters; None when there is no such result (missing, damaged, written by
    `track` or by a batch with other parameters or another input), so the recording is tracked."""
    path = job.result_path(out_dir)
    if not path.is_file():
        return None
    try:
        stored = read_npz(path, str(path), ResultError, (INPUT_KEY, SUMMARY_KEY), "")
        before, row = (decode_json(str(stored[k][()])) for k in (INPUT_KEY, SUMMARY_KEY))
    except (ResultError, KeyError, ValueError):
        return None
    if not isinstance(before, dict) or not isinstance(row, dict):
        return None
    if before.get("params_sha256") != params_sha256:
        return None
    try:
        now = file_stats(job)
        same = {k: before.get(k) for k in now} == now or before.get("sha256") == content_hash(job)
    except OSError:
        return None
    return row if same else None
