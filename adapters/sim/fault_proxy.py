"""A TCP fault proxy on 127.0.0.1 between a client and one simulated device, switchable at run time.

``FaultProxy(upstream_port)`` generalises ``FreezableProxy`` (it is one: ``freeze()``/``thaw()``,
``start()``/``stop()`` keep their meaning) with five modes, set by ``await set_mode(mode, ...)``:

* ``pass`` — bytes flow both ways unchanged;
* ``latency`` — every chunk is delivered ``latency_ms`` after it arrived, in each direction (a
  request/response round trip gains ``2 · latency_ms``); order is kept, pipelining too;
* ``blackhole`` — connections are accepted (new ones too) and stay open, but nothing is forwarded
  or answered: bytes arriving in this mode are discarded (a cable pulled behind a switch);
* ``reset`` — every open connection is reset (``SO_LINGER 0`` then close: the peer sees an RST,
  not a FIN) and every new connection is accepted and reset at once;
* ``refuse`` — the listener is closed (connect gets *connection refused*) and open connections are
  reset, like a device whose server process is gone; leaving the mode listens on the same port.

Bounded: at most ``max_connections`` client connections (more are reset on accept), at most
``max_chunks`` chunks in flight per direction under latency (the reader then waits). Local only:
the listener and the upstream are on a loopback address; anything else raises ``ValueError``.
``connections`` counts the client connections accepted so far; ``active`` those open now.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
import time

from adapters.sim.proxy import FreezableProxy, free_port

MODES = ("pass", "latency", "blackhole", "reset", "refuse")
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _rst(writer: asyncio.StreamWriter) -> None:
    """Close ``writer``'s socket with SO_LINGER 0, so the peer gets an RST."""
    sock = writer.get_extra_info("socket")
    with contextlib.suppress(OSError, AttributeError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    with contextlib.suppress(Exception):
        writer.transport.abort()


class FaultProxy(FreezableProxy):
    """Byte pipe between clients and one upstream server with pass/latency/blackhole/reset/refuse
    (see the module docstring)."""

    def __init__(self, upstream_port: int, host: str = "127.0.0.1", *, mode: str = "pass",
                 latency_ms: float = 0.0, max_connections: int = 32, max_chunks: int = 256):
        if host not in _LOOPBACK:
            raise ValueError(f"FaultProxy is local only (loopback), not {host!r}")
        super().__init__(upstream_port, host)
        self._check(mode, latency_ms)
        self.mode = mode
        self.latency_ms = float(latency_ms)
        self.max_connections = int(max_connections)
        self.max_chunks = int(max_chunks)
        self.connections = 0
        self._clients: dict[asyncio.StreamWriter, asyncio.StreamWriter | None] = {}

    @staticmethod
    def _check(mode: str, latency_ms: float) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        if not 0 <= latency_ms <= 60_000:
            raise ValueError(f"latency_ms must be in [0, 60000], not {latency_ms}")

    @property
    def active(self) -> int:
        return len(self._clients)

    @property
    def listening(self) -> bool:
        return self._server is not None

    async def start(self, port: int = 0) -> int:
        """Listen on ``port`` (0: a free one, or the previous one); in ``refuse`` mode only the
        port is reserved for later (a free one is picked and released)."""
        if self.mode == "refuse":
            if not (port or self.port):
                self.port = free_port()
            return self.port
        return await super().start(port)

    async def set_mode(self, mode: str, latency_ms: float | None = None) -> None:
        """Switch mode at run time (``latency_ms`` for ``latency``; kept otherwise)."""
        self._check(mode, self.latency_ms if latency_ms is None else latency_ms)
        if latency_ms is not None:
            self.latency_ms = float(latency_ms)
        old, self.mode = self.mode, mode
        if mode in ("reset", "refuse"):
            self.reset_all()
        if mode == "refuse" and self._server is not None:
            self._server.close()
            self._server = None
        elif old == "refuse" and mode != "refuse" and self.port is not None:
            await FreezableProxy.start(self, self.port)

    def reset_all(self) -> None:
        """Reset every open connection (both legs) now."""
        for c_writer, u_writer in list(self._clients.items()):
            _rst(c_writer)
            if u_writer is not None:
                _rst(u_writer)

    async def stop(self) -> None:
        self.reset_all()
        await super().stop()
        self._clients.clear()

    def _admit(self, c_writer: asyncio.StreamWriter) -> bool:
        self.connections += 1
        return self.mode not in ("reset", "refuse") and len(self._clients) < self.max_connections

    def _drop(self, writer: asyncio.StreamWriter) -> None:
        _rst(writer)

    def _opened(self, c_writer: asyncio.StreamWriter,
                u_writer: asyncio.StreamWriter | None) -> None:
        self._clients[c_writer] = u_writer

    def _closed(self, c_writer: asyncio.StreamWriter) -> None:
        self._clients.pop(c_writer, None)

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue = asyncio.Queue(self.max_chunks)
        sender = asyncio.ensure_future(self._send(queue, writer))
        try:
            with contextlib.suppress(ConnectionError, asyncio.CancelledError, OSError):
                while data := await reader.read(65536):
                    if sender.done():  # the other side is gone
                        break
                    if self.mode == "blackhole":
                        continue  # accepted, never forwarded
                    delay = self.latency_ms / 1000.0 if self.mode == "latency" else 0.0
                    await queue.put((time.monotonic() + delay, data))
                await queue.put(None)
                await sender
        finally:
            sender.cancel()

    async def _send(self, queue: asyncio.Queue, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, asyncio.CancelledError, OSError):
            while (item := await queue.get()) is not None:
                due, data = item
                if (wait := due - time.monotonic()) > 0:
                    await asyncio.sleep(wait)
                await self._flowing.wait()  # FreezableProxy.freeze(): hold, deliver on thaw
                if self.mode == "blackhole":
                    continue
                writer.write(data)
                await writer.drain()
