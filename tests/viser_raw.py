"""A raw viser client for tests: speaks viser 1.1.1's websocket protocol without a browser.

Client -> server: one msgpack map per websocket binary frame, ``{"type": "GuiUpdateMessage", "uuid": ...,
"updates": {"value": ...}}`` (what viser's page sends: ``WebsocketClientWorker.ts`` ``msgpack.encode``;
``ControlPanel/Generated.tsx`` ``setValue``). The subprotocol ``viser-v<version>`` is required.
Server -> client: batches ``[u64 size][u64 compressed size][zstd msgpack {"messages": [...]}][binary buffers]``
(``infra/_infra.py`` ``_message_producer``).
"""

from __future__ import annotations

import time

import msgspec
import viser
import zstandard
from websockets.sync.client import connect


def open_client(lab, origin: str | None = "own", token: str | None = "own", host: str | None = None, path="/"):
    """A websocket to a running lab (raises websockets' InvalidStatus if it is refused)."""
    origin = lab.base_url if origin == "own" else origin
    token = lab.access.token if token == "own" else token
    query = f"?token={token}" if token else ""
    headers = {"Host": host} if host else None
    before = set(lab.server.get_clients())
    ws = connect(f"ws://127.0.0.1:{lab.port}{path}{query}", origin=origin, open_timeout=10,
                 subprotocols=[f"viser-v{viser.__version__}"], additional_headers=headers, max_size=None)
    ws.send(CAMERA)  # a page is a viser client from its first camera message on
    t0 = time.monotonic()
    while not set(lab.server.get_clients()) - before and time.monotonic() - t0 < 10:
        time.sleep(0.02)
    return ws


def encode(message: dict) -> bytes:
    return msgspec.msgpack.encode(message)


CAMERA = encode({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 5.0],
                 "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800,
                 "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]})


def gui_update(uuid: str, value, prop: str = "value") -> bytes:
    return encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {prop: value}})


def decode(raw: bytes) -> list[dict]:
    """The messages of one server batch."""
    size = int.from_bytes(raw[:8], "little")
    csize = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + csize], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def receive(ws, seconds: float) -> list[dict]:
    """Every message the server sends within ``seconds``."""
    out: list[dict] = []
    end = time.monotonic() + seconds
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return out
        try:
            raw = ws.recv(timeout=left)
        except TimeoutError:
            return out
        out.extend(decode(raw))


def notifications(messages: list[dict]) -> list[str]:
    """Title: body of the notifications shown in these messages."""
    return [f"{m['props']['title']}: {m['props']['body']}" for m in messages if m.get("type") ==
            "NotificationShowMessage"]


def gui_values(messages: list[dict], uuid: str) -> list:
    return [m["updates"]["value"] for m in messages if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid
            and "value" in m.get("updates", {})]
