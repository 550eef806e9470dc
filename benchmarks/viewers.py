"""Simulated classroom viewers: websocket clients speaking viser's protocol to a dashboard on 127.0.0.1,
in a process of their own (``ViewerProcess``), so that their decoding does not hold the server's GIL.

Each viewer reads every message window as a browser would receive it, decodes its metadata (zstd + msgpack)
and counts bytes, windows, and windows that update the 3D scene; one more viewer ("stalled") completes the
handshake and never reads, so its TCP buffers fill and the server's sends to it block. The parent asks for
``counts()`` at the start and end of each phase and takes rates from the differences.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

SCENE_MESSAGE = "SceneNodeUpdateMessage"
BINARY = "(binary arrays, raw)"
MESSAGE_LIMIT = 64 * 1024 * 1024  # the first window carries the whole scene and plotly.js
STALLED_RECEIVE_BUFFER = 4096  # bytes: the stalled viewer's kernel buffer, so that it fills at once


@dataclass
class ViewerCounts:
    """What one viewer received so far."""

    bytes: int = 0
    windows: int = 0
    scene_windows: int = 0
    # Uncompressed msgpack bytes per message type (the wire carries them zstd-compressed), and the raw
    # bytes of the arrays they carry (scene positions, colours), which go uncompressed.
    by_type: dict[str, int] = field(default_factory=dict)

    def copy(self) -> ViewerCounts:
        return ViewerCounts(self.bytes, self.windows, self.scene_windows, dict(self.by_type))


def camera_hello() -> bytes:
    """What a browser sends first: its camera. viser counts a client as connected (and the dashboard
    gives it its control panel) only once its first camera message arrives."""
    import msgspec
    from viser import _messages

    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.2, -1.25, 0.57),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=760,
        image_width=1280,
        look_at=(0.2, 0.0, 0.37),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(camera.as_serializable_dict())


def updates_scene(window: bytes) -> bool:
    """Whether a window holds a scene node update: a substring test on the decompressed metadata, so
    that 100 viewers in one process cost little CPU (``message_types`` decodes it properly)."""
    import zstandard

    compressed_size = int.from_bytes(window[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(
        window[16 : 16 + compressed_size], max_output_size=MESSAGE_LIMIT
    )
    return SCENE_MESSAGE.encode() in inner


def message_types(window: bytes, sizes: bool = False) -> list[tuple[str, int]]:
    """(type, metadata bytes or 0) of each message in one window of viser's wire format: 8 bytes of the
    decompressed size, 8 of the compressed size, the zstd-compressed msgpack, then binary buffers."""
    import msgspec
    import zstandard

    compressed_size = int.from_bytes(window[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(
        window[16 : 16 + compressed_size], max_output_size=MESSAGE_LIMIT
    )
    decoded = msgspec.msgpack.decode(inner)
    if not sizes:
        return [(m["type"], 0) for m in decoded["messages"]]
    types = [(_itemised(m), len(msgspec.msgpack.encode(m))) for m in decoded["messages"]]
    return [*types, (BINARY, sum(decoded["binaryBufferLengths"]))]


def _itemised(message: dict) -> str:
    """A message's type, with the properties an update message carries ("GuiUpdateMessage: content")."""
    updates = message.get("updates")
    if not isinstance(updates, dict):
        return message["type"]
    return f"{message['type']}: {', '.join(sorted(updates))}"


async def _view(url: str, counts: ViewerCounts, connected: list, index: int, itemise: bool) -> None:
    import viser
    from websockets.asyncio.client import connect

    subprotocols = [f"viser-v{viser.__version__}"]
    async with connect(url, subprotocols=subprotocols, max_size=MESSAGE_LIMIT, open_timeout=120) as socket_:
        await socket_.send(camera_hello())
        connected[index] = True
        async for window in socket_:
            counts.bytes += len(window)
            counts.windows += 1
            if not itemise:
                counts.scene_windows += updates_scene(window)
                continue
            types = message_types(window, sizes=True)
            counts.scene_windows += any(name.startswith(SCENE_MESSAGE) for name, _ in types)
            for name, size in types:
                counts.by_type[name] = counts.by_type.get(name, 0) + size


async def _stall(url: str, connected: list, index: int) -> None:
    """Handshake, then never read: the kernel buffer fills and the server's writes to it block."""
    import viser
    from websockets.asyncio.client import connect

    host, port = url.removeprefix("ws://").split(":")
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, STALLED_RECEIVE_BUFFER)
    raw.connect((host, int(port)))
    subprotocols = [f"viser-v{viser.__version__}"]
    async with connect(
        url, sock=raw, subprotocols=subprotocols, max_size=MESSAGE_LIMIT, max_queue=1
    ) as socket_:
        await socket_.send(camera_hello())
        connected[index] = True
        await asyncio.Event().wait()  # forever: the parent ends the process


def _serve(url: str, viewers: int, stalled: bool, pipe) -> None:
    """The process: ``viewers`` reading clients (the first itemises its bytes by message type) and maybe
    one stalled one; answers each request on ``pipe`` with (time, counts per viewer, connected)."""

    async def main() -> None:
        counts = [ViewerCounts() for _ in range(viewers)]
        connected = [False] * (viewers + stalled)
        tasks = [
            asyncio.create_task(_view(url, counts[index], connected, index, itemise=index == 0))
            for index in range(viewers)
        ]
        if stalled:
            tasks.append(asyncio.create_task(_stall(url, connected, viewers)))
        loop = asyncio.get_running_loop()
        while True:
            request = await loop.run_in_executor(None, pipe.recv)
            failed = [repr(task.exception()) for task in tasks if task.done() and not task.cancelled()]
            if request == "stop":
                break
            pipe.send((time.perf_counter(), [c.copy() for c in counts], sum(connected), failed))
        for task in tasks:
            task.cancel()

    asyncio.run(main())


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc); NaN when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class ViewerProcess:
    """``viewers`` reading clients and one stalled one on ``ws://127.0.0.1:port``, in a spawned process."""

    def __init__(self, port: int, viewers: int, *, stalled: bool = True):
        context = multiprocessing.get_context("spawn")
        self._pipe, child = context.Pipe()
        self.process = context.Process(
            target=_serve, args=(f"ws://127.0.0.1:{port}", viewers, stalled, child), daemon=True
        )
        self.process.start()
        self.expected = viewers + stalled

    def counts(self) -> tuple[float, list[ViewerCounts], int, list[str]]:
        """(time, counts per reading viewer, viewers connected, errors of viewers that ended)."""
        self._pipe.send("counts")
        return self._pipe.recv()

    def wait_connected(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            _, counts, connected, failed = self.counts()
            if failed:
                raise RuntimeError(f"viewers failed: {failed[:3]}")
            if connected == self.expected and all(c.windows > 0 for c in counts):
                return
            time.sleep(0.5)
        raise TimeoutError(f"only {connected} of {self.expected} viewers connected in {timeout} s")

    def stop(self) -> None:
        if self.process.is_alive():
            self._pipe.send("stop")
            self.process.join(10)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5)
