"""Server-sent events to the page, bounded: at most `max_clients` streams, each with a queue
bounded in frames and bytes. A client that falls behind (its queue full) is dropped and counted;
its browser's EventSource reconnects by itself and starts again from the current frame.

Frames are whole views (the site table, one building, one trial), built once per tick for every
client of a topic and only when their source changed, so a flood of states costs one frame per
tick, not one per message.
"""

from __future__ import annotations

import asyncio
import json
from collections import deque
from collections.abc import Callable

MAX_CLIENTS = 32
QUEUE_FRAMES, QUEUE_BYTES = 8, 2 * 1024 * 1024  # per client
TICK_S = 0.2  # at most 5 frames a second per topic
PING_S = 15.0  # a comment line on a quiet stream (a dead client's socket shows up as an error)


class TooManyClients(Exception):
    pass


class Client:
    def __init__(self, topic: str):
        self.topic = topic
        self.frames: deque[bytes] = deque()
        self.bytes = 0
        self.dropped = False
        self.sent_version = None
        self._wake = asyncio.Event()

    def offer(self, data: bytes) -> bool:
        """Queue a frame; False (and the client is dropped) when its queue is full."""
        if len(self.frames) >= QUEUE_FRAMES or self.bytes + len(data) > QUEUE_BYTES:
            self.dropped = True
            self._wake.set()
            return False
        self.frames.append(data)
        self.bytes += len(data)
        self._wake.set()
        return True

    async def next(self, timeout: float = PING_S) -> bytes | None:
        """The next frame, a ping comment after `timeout` of quiet, or None once dropped."""
        while not self.frames and not self.dropped:
            self._wake.clear()
            try:
                await asyncio.wait_for(self._wake.wait(), timeout)
            except asyncio.TimeoutError:
                return b": ping\n\n"
        if self.dropped:
            return None
        data = self.frames.popleft()
        self.bytes -= len(data)
        return data


def sse(frame: dict) -> bytes:
    return b"data: " + json.dumps(frame, separators=(",", ":")).encode() + b"\n\n"


class Hub:
    """Topics are names ("site", "building/ID", "trial/ID"); `source(topic)` gives (version,
    frame builder) or None for a topic that does not exist."""

    def __init__(self, source: Callable[[str], tuple[int, Callable[[], dict]] | None],
                 metrics=None, max_clients: int = MAX_CLIENTS, tick_s: float = TICK_S):
        self.source, self.m = source, metrics
        self.max_clients, self.tick_s = max_clients, tick_s
        self.clients: set[Client] = set()
        self.dropped = 0  # slow clients dropped
        self.refused = 0  # connections refused: too many clients
        self._task: asyncio.Task | None = None

    def connect(self, topic: str) -> Client:
        if len(self.clients) >= self.max_clients:
            self.refused += 1
            if self.m is not None:
                self.m.clients_refused.inc()
            raise TooManyClients(f"{len(self.clients)} streams open (at most {self.max_clients})")
        c = Client(topic)
        self.clients.add(c)
        self._push(c)  # the current view at once
        self._gauge()
        return c

    def disconnect(self, c: Client) -> None:
        self.clients.discard(c)
        self._gauge()

    def _gauge(self) -> None:
        if self.m is not None:
            self.m.clients.set(len(self.clients))

    def _push(self, c: Client, frames: dict | None = None) -> None:
        found = self.source(c.topic)
        if found is None:
            return
        version, build = found
        if version == c.sent_version:
            return
        key = (c.topic, version)
        if frames is not None and key in frames:
            data = frames[key]
        else:
            data = sse(build())
            if frames is not None:
                frames[key] = data
        c.sent_version = version
        if not c.offer(data):
            self.dropped += 1
            if self.m is not None:
                self.m.clients_dropped.inc()
            self.disconnect(c)

    async def run(self) -> None:
        while True:
            frames: dict = {}  # each (topic, version) serialised once per tick
            for c in list(self.clients):
                self._push(c, frames)
            await asyncio.sleep(self.tick_s)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self.run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
