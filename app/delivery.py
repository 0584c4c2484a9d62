"""One frame, one message: how a frame's updates reach every browser together.

viser sends each client windows of queued messages and applies a window at once in the page.
`server.atomic()` keeps a window from being cut while the block is open, but the sender checks
that per message: when the next frame's block opens from another thread while a sender is
halfway through collecting the previous frame (a thread switch can land anywhere), the page
gets half a frame, its mesh of frame n over the cloud of frame n - 1. Opening the block on the
server's event loop, where the senders run, can only land between two collections, so every
window holds whole frames. A window also holds at most `window_messages` messages, which is
why a frame is kept well under it (tests count them).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Iterator

import viser

OPEN_TIMEOUT_S = 2.0  # a loop that does not answer in this long is stopped or stuck: go on


def window_messages(server: viser.ViserServer) -> int:
    """The most messages viser puts in one websocket message."""
    return int(server._websock_server.get_message_buffer().max_window_size)


@contextlib.contextmanager
def whole_frame(server: viser.ViserServer) -> Iterator[None]:
    """`server.atomic()`, opened on the server's event loop so no sender is mid-window (opened
    here when the loop does not run or does not answer: a stopped server sends nothing anyway)."""
    block = server.atomic()
    loop = server.get_event_loop()
    lock = threading.Lock()
    state = {"opened": False, "given_up": False}
    opened = threading.Event()

    def open_block() -> None:
        with lock:
            if not state["given_up"]:
                block.__enter__()
                state["opened"] = True
        opened.set()

    try:
        on_loop = asyncio.get_running_loop() is loop
    except RuntimeError:
        on_loop = False
    if not on_loop and loop.is_running():
        try:
            loop.call_soon_threadsafe(open_block)
            opened.wait(OPEN_TIMEOUT_S)
        except RuntimeError:  # closed meanwhile
            pass
    with lock:
        state["given_up"] = True
        if not state["opened"]:
            block.__enter__()
    try:
        yield
    finally:
        block.__exit__(None, None, None)
