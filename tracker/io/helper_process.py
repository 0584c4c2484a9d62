"""Starting a helper process that runs one of this package's modules, talking over a socket.

A child started through multiprocessing's spawn or forkserver imports the parent's main script
again, which runs whatever a user's script does at its top level; a helper started as
`python -P -m MODULE FD` imports only this package, from where this process found it, whatever
its working directory (-P: a checkout of another version in the cwd must not shadow it).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from multiprocessing.connection import Connection
from pathlib import Path


def start_helper(module: str) -> tuple[subprocess.Popen, Connection]:
    """`python -m module FD` with FD its end of a socket pair; the process and our end (see
    `end_helper`)."""
    ours, theirs = socket.socketpair()
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    process = subprocess.Popen([sys.executable, "-P", "-m", module, str(theirs.fileno())],
                               pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env)
    theirs.close()
    return process, Connection(ours.detach())


def end_helper(process: subprocess.Popen, conn: Connection | None, wait_s: float) -> None:
    """Ask the helper to stop (when its connection is still open), close our end, and wait up to
    `wait_s` for it to exit before killing it."""
    if conn is not None:
        try:
            conn.send(("stop",))
        except OSError:
            pass  # already gone
        conn.close()
    try:
        process.wait(wait_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
