"""A TCP proxy on 127.0.0.1 that can freeze: the fault injector in front of the simulated servers.

``FreezableProxy(upstream_port)`` listens on a free (or given) port and pipes bytes both ways.
``freeze()`` stops forwarding in both directions but keeps every socket open (and still accepts
new connections), like a PLC whose task hangs; ``thaw()`` resumes. ``stop()`` closes the listener
and resets every connection. Touches only local sockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import socket
import time
from pathlib import Path

_PORTS = random.Random(os.getpid() ^ time.time_ns())


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port() -> int:
    """A currently free TCP port on 127.0.0.1, picked at random *below* the kernel's ephemeral
    range: the port is bound later (and again after a restart), and a port-0 bind of any other
    process (a second test worker, a client) can never take it in between, as it could take a
    port the kernel handed out."""
    low = _ephemeral_low()
    for _ in range(200):
        port = _PORTS.randint(max(1024, low - 12000), low - 1)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket() as s:  # that range is full: whatever the kernel gives
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FreezableProxy:
    """Byte pipe between clients and one upstream server, with freeze/thaw."""

    def __init__(self, upstream_port: int, host: str = "127.0.0.1"):
        self.upstream_port = upstream_port
        self.host = host
        self.port: int | None = None
        self._server: asyncio.base_events.Server | None = None
        self._flowing = asyncio.Event()
        self._flowing.set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task] = set()

    @property
    def frozen(self) -> bool:
        return not self._flowing.is_set()

    def freeze(self) -> None:
        self._flowing.clear()

    def thaw(self) -> None:
        self._flowing.set()

    async def start(self, port: int = 0) -> int:
        """Listen on ``port`` (0: a free one, or the previous one after a stop); returns it."""
        if port or self.port:
            self._server = await asyncio.start_server(self._handle, self.host,
                                                      port or self.port)
        else:  # a port below the ephemeral range, so it is still ours after a restart
            for attempt in range(5):
                try:
                    self._server = await asyncio.start_server(self._handle, self.host,
                                                              free_port())
                    break
                except OSError:
                    if attempt == 4:
                        raise
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    async def stop(self) -> None:
        """Close the listener and reset all connections."""
        if self._server is not None:
            self._server.close()
            self._server = None
        for w in list(self._writers):
            with contextlib.suppress(Exception):
                w.transport.abort()
        for t in list(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._writers.clear()

    # hooks for subclasses (FaultProxy): admission, how to drop a socket, connection bookkeeping

    def _admit(self, c_writer: asyncio.StreamWriter) -> bool:
        return True

    def _drop(self, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(Exception):
            writer.transport.abort()

    def _opened(self, c_writer: asyncio.StreamWriter,
                u_writer: asyncio.StreamWriter | None) -> None:
        pass

    def _closed(self, c_writer: asyncio.StreamWriter) -> None:
        pass

    async def _handle(self, c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter):
        if not self._admit(c_writer):
            self._drop(c_writer)
            return
        self._writers.add(c_writer)
        self._opened(c_writer, None)
        try:
            u_reader, u_writer = await asyncio.open_connection(self.host, self.upstream_port)
        except OSError:
            self._drop(c_writer)
            self._writers.discard(c_writer)
            self._closed(c_writer)
            return
        self._writers.add(u_writer)
        self._opened(c_writer, u_writer)
        pumps = [asyncio.ensure_future(self._pump(c_reader, u_writer)),
                 asyncio.ensure_future(self._pump(u_reader, c_writer))]
        self._tasks.update(pumps)
        try:
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in pumps:
                t.cancel()
            for w in (c_writer, u_writer):
                with contextlib.suppress(Exception):
                    w.close()
                self._writers.discard(w)
            self._tasks.difference_update(pumps)
            self._closed(c_writer)

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, asyncio.CancelledError, OSError):
            while data := await reader.read(65536):
                await self._flowing.wait()
                writer.write(data)
                await writer.drain()
