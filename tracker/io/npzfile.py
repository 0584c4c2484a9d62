"""Safe reading and atomic writing of .npz files (recordings and results share both).

Reading never unpickles, and turns every way a file can be damaged into one sentence.
Writing goes to a temporary name in the same folder and is renamed into place, so a crash, a
full disk or Ctrl-C leaves either the old file or the complete new one, never a partial file.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

NPZ_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip with members; an empty zip
NPY_MAGIC = b"\x93NUMPY"


def read_npz(
    path: Path, where: str, error: type[Exception], keys: Iterable[str] | None, redo: str
) -> dict[str, np.ndarray]:
    """The arrays of `keys` (all when None) from `path`, read-only; `error(sentence)` otherwise.

    `where` names the file in messages ("Recording 'x.npz'"); `redo` says how to get a good one.
    """
    if path.is_dir():
        raise error(f"{where} is a folder, not a file; pass the .npz file itself.")
    try:
        with path.open("rb") as fh:
            magic = fh.read(6)
    except FileNotFoundError:
        raise error(f"{where} does not exist; check the path.") from None
    except OSError as exc:
        raise error(f"{where} cannot be read ({exc.strerror}); check it.") from exc
    if magic.startswith(NPY_MAGIC):
        raise error(f"{where} is a single .npy array, not an .npz file; {redo}.")
    if not magic.startswith(NPZ_MAGIC):
        raise error(f"{where} is not an .npz (zip) file; {redo}.")
    arrays: dict[str, Any] = {}
    key = ""
    try:
        with np.load(path, allow_pickle=False) as npz:
            wanted = npz.files if keys is None else [k for k in keys if k in npz.files]
            for key in wanted:
                arrays[key] = npz[key]
    except Exception as exc:  # the damaged bytes, not this code, decide what zipfile raises
        if isinstance(exc, ValueError) and "allow_pickle" in str(exc):
            raise error(
                f"{where} stores '{key}' as a pickled object array, which is never loaded "
                "because unpickling can run code; re-save it with plain numeric and string arrays."
            ) from None
        raise error(f"{where} is damaged or truncated ({type(exc).__name__}: {exc}); {redo}.") from exc
    for value in arrays.values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return arrays


def write_npz_atomic(path: Path, arrays: Mapping[str, np.ndarray], where: str,
                     error: type[Exception], compression: int = zipfile.ZIP_DEFLATED) -> None:
    """Write `arrays` as an .npz at `path` via a temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with tmp.open("xb") as fh:
            with zipfile.ZipFile(fh, "w", compression=compression, compresslevel=9) as zf:
                for key, value in arrays.items():
                    with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, value, allow_pickle=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _remove_quietly(tmp)
        raise error(
            f"{where}: {exc.strerror or exc}; check that the folder exists, is writable and "
            "has free space."
        ) from exc
    except BaseException:
        _remove_quietly(tmp)
        raise


def _remove_quietly(tmp: Path) -> None:
    """Remove a temporary file if it is there. Never raises: where the write failed because the
    folder is missing, a file or unwritable, removing fails too, and the write's error is the one
    to report."""
    with contextlib.suppress(OSError):
        tmp.unlink(missing_ok=True)


def decode_json(text: str) -> Any:
    """`json.loads(text)`, with every way stored text can fail to decode raised as ValueError.

    Besides malformed JSON, json.loads raises RecursionError on deeply nested arrays and a
    ValueError of its own on integers longer than Python converts; a file must not crash on them.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise ValueError("nested too deeply") from None
    except ValueError as exc:
        raise ValueError(str(exc).split(";")[0]) from None


def describe(value: Any) -> str:
    """"float64 (3, 4)" for an array, the type name otherwise: for error messages."""
    if isinstance(value, np.ndarray):
        return f"{value.dtype} {value.shape}"
    return type(value).__name__


def mismatch(value: Any, dtype: type[np.generic], ndim: int, shape_text: str) -> str | None:
    """Why `value` is not an array of `dtype` (any byte order) and rank `ndim`, or None if it is."""
    want = np.dtype(dtype)
    if (
        not isinstance(value, np.ndarray)
        or value.dtype.kind != want.kind
        or (want.kind != "U" and value.dtype.itemsize != want.itemsize)
        or value.ndim != ndim
    ):
        kind = "unicode" if want.kind == "U" else want.name
        return f"must be {kind} {shape_text} but is {describe(value)}"
    return None
