"""The control endpoint's front door: a TCP relay that limits how often one address
may connect.

Part: control (its input).  Thread ownership: its own thread, ``control-guard``, running
an asyncio loop; it touches nothing of the daemon's.

Zenoh checks a control session's password (or certificate) inside its transport
handshake, where ergorig cannot see it fail, and answers as fast as it is asked: 545
guesses a second were possible.  So the control session listens on a private loopback
port, and this relay listens where the operators connect, relaying bytes unchanged
both ways (TLS passes through untouched).  Each address gets :data:`BURST` connections,
then :data:`RATE` a second (a token bucket): an operator's command is one connection,
a guessing loop is held to :data:`RATE` guesses a second.  An address may hold
:data:`PER_SOURCE` connections at once, and one that sends nothing in :data:`IDLE_S`
is closed.  (Telling a failed handshake from a finished request at the TCP level was
tried and dropped: the daemon's close of a finished session can reach the relay before
the client's own.)  The e-stop datagram (:mod:`daq.estop`) does not pass here: an
address over its limit can still stop the brake.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

BURST = 50                # connections an address may open at once, before the rate
RATE = 10.0               # connections a second, sustained, per address
PER_SOURCE = 16           # connections open at once from one address
IDLE_S = 1.0              # a connection that says nothing this long is closed
SAY_EVERY_S = 60.0        # an address over its rate is logged at most this often
_CHUNK = 65536


@dataclass
class Source:
    tokens: float = BURST
    at: float = field(default_factory=time.monotonic)
    open: int = 0
    said_at: float = -1e9         # when its limit was last logged


@dataclass
class GuardCounts:
    relayed: int = 0
    refused_rate: int = 0
    refused_busy: int = 0
    idle_closed: int = 0
    by_source: dict[str, Source] = field(default_factory=lambda: defaultdict(Source))


class ControlGuard:
    """Relays ``host:port`` to the control session on ``127.0.0.1:upstream``."""

    def __init__(self, host: str, port: int, upstream: int):
        self.host, self.upstream = host, upstream
        self.n = GuardCounts()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._server: asyncio.base_events.Server | None = None
        self._thread = threading.Thread(target=self._run, args=(host, port),
                                        name="control-guard", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            self._thread.join()
            raise self._error
        assert self._server is not None
        self.port = int(self._server.sockets[0].getsockname()[1])

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(
                asyncio.start_server(self._serve, host, port, reuse_address=True))
        except OSError as e:
            self._error = e
            self._ready.set()
            self._loop.close()
            return
        self._ready.set()
        try:
            self._loop.run_forever()
        finally:
            self._server.close()
            self._loop.run_until_complete(self._server.wait_closed())
            pending = asyncio.all_tasks(self._loop)
            for t in pending:
                t.cancel()
            self._loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            self._loop.close()

    def _admit(self, addr: str, src: Source) -> bool:
        now = time.monotonic()
        src.tokens = min(BURST, src.tokens + RATE * (now - src.at))
        src.at = now
        if src.tokens < 1.0:
            self.n.refused_rate += 1
            if now - src.said_at > SAY_EVERY_S:
                src.said_at = now
                log.warning("control: %s is over %g connections a second; refusing its "
                            "connections while it is", addr, RATE)
            return False
        src.tokens -= 1.0
        if src.open >= PER_SOURCE:
            self.n.refused_busy += 1
            return False
        return True

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        addr = str(writer.get_extra_info("peername")[0])
        src = self.n.by_source[addr]
        if not self._admit(addr, src):
            writer.close()
            return
        src.open += 1
        try:
            await self._relay(reader, writer)
        except asyncio.CancelledError:
            return              # the guard is closing: the connection goes with it
        finally:
            src.open -= 1
            with contextlib.suppress(Exception):
                writer.close()

    async def _relay(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            first = await asyncio.wait_for(reader.read(_CHUNK), IDLE_S)
        except TimeoutError:
            self.n.idle_closed += 1
            return
        if not first:
            return
        try:
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.upstream)
        except OSError:
            return
        self.n.relayed += 1
        up_w.write(first)

        async def pump(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            try:
                while data := await r.read(_CHUNK):
                    w.write(data)
                    await w.drain()
            except (ConnectionError, OSError):
                pass
            finally:
                with contextlib.suppress(Exception):
                    w.close()

        await asyncio.gather(pump(reader, up_w), pump(up_r, writer), return_exceptions=True)

    def counts(self) -> dict[str, int]:
        n = self.n
        return {"relayed": n.relayed, "refused_rate": n.refused_rate,
                "refused_busy": n.refused_busy, "idle_closed": n.idle_closed}

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join()


def free_loopback_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
