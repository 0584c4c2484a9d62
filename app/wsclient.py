"""A minimal viser websocket client: connects as a browser tab would, reads and decodes what the
server sends, and leaves. For soak runs and tests of the server; it draws nothing.

A viser payload is [8 bytes: msgpack size][8 bytes: compressed size][zstd msgpack][binary
buffers]; the msgpack holds {"messages": [{"type": ...}, ...], ...}.
"""

from __future__ import annotations

import time

import msgspec
import viser
import zstandard
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect


def decode_payload(payload: bytes) -> list[dict]:
    """The messages of one server payload (binary buffers left out)."""
    size = int.from_bytes(payload[:8], "little")
    compressed = int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class ViewerClient:
    """One connection to a viser server on `host:port`, speaking its version's subprotocol."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 10.0,
                 max_queue: int | None = None) -> None:  # fmt: skip
        self.messages = 0
        self.bytes = 0
        self.types: set[str] = set()
        self.closed: str | None = None  # why the server closed the connection, once it has
        # The receive queue is unbounded by default: with a bound (websockets' default is 16
        # payloads) the background thread stops reading when the queue is full, stops answering
        # the server's pings, and the server drops a client that reads in bursts, as the soak's
        # does, after its 20 s ping timeout. A bound makes a tab that has stopped reading.
        self._ws = connect(f"ws://{host}:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                           open_timeout=timeout, max_size=None, max_queue=max_queue)  # fmt: skip

    def send_camera(self, width: int = 1280, height: int = 800) -> None:
        """Report a viewer camera, as a browser does once its canvas is up: viser counts a client
        as connected (server.get_clients(), on_client_connect) from this message on."""
        self._ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (0.0, 0.0, -3.0),
            "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": height, "image_width": width,
            "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0),
        }))  # fmt: skip

    def read(self, timeout: float) -> int:
        """Read and decode one payload (waiting up to `timeout` s); returns its message count,
        0 when nothing came in time or the server closed the connection."""
        try:
            payload = self._ws.recv(timeout=timeout)
        except TimeoutError:
            return 0
        except ConnectionClosed as exc:
            self.closed = str(exc)
            return 0
        messages = decode_payload(payload)
        self.messages += len(messages)
        self.bytes += len(payload)
        self.types.update(str(m.get("type")) for m in messages)
        return len(messages)

    def read_until(self, message_type: str, timeout: float) -> bool:
        """Read payloads until one holds a message of `message_type` (e.g. "ReplayDoneMessage", the
        end of what a new tab is sent); False if none came within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while message_type not in self.types:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.read(min(left, 0.5))
        return True

    def close(self) -> None:
        self._ws.close()
