"""The e-stop datagram: a brake release that needs no session.

Part: control (an input of the control part).  Thread ownership: its own thread,
``estop-udp``, which only calls :meth:`daq.daemon.Daemon.safety_release` (locked).

An e-stop must get through whatever else holds the control endpoint: idle or
half-open TCP connections, a password-guessing loop, a session limit.  So besides the
authenticated control request (:mod:`daq.control_api`), the daemon listens for one UDP
datagram, ``ergorig-estop <rig>``, and answers ``ergorig-estop-ack <rig>`` once the
release is sent.  No handshake, no state per sender, nothing to exhaust: a flood of
datagrams costs the daemon one ``recvfrom`` each, and releases at most once every
:data:`MIN_INTERVAL_S`.

It is deliberately unauthenticated, as an e-stop button on the rig is: whoever can
reach the port can release the brake (the safe state), never apply it.  It listens on
loopback by default; give it a lab address only where everyone who can send to it may
stop a session.  ``ergorig control estop`` sends it first, then the session request.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

MAX_DATAGRAM = 256
MIN_INTERVAL_S = 0.05      # releases at most this often, whatever the datagram rate


def request(rig_id: str) -> bytes:
    return f"ergorig-estop {rig_id}".encode()


def ack(rig_id: str) -> bytes:
    return f"ergorig-estop-ack {rig_id}".encode()


class EstopListener:
    """Listens on ``host:port`` (UDP) for ``rig_id``'s e-stop; ``release(why)`` is called
    for each one (at most every :data:`MIN_INTERVAL_S`), and every sender gets its ack."""

    def __init__(self, host: str, port: int, rig_id: str, release: Callable[[str], None]):
        self.rig_id = rig_id
        self.release = release
        self.received = 0
        self.released = 0
        self._want, self._ack = request(rig_id), ack(rig_id)
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                   socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.settimeout(0.2)
        self.port = int(self._sock.getsockname()[1])
        self._stop = threading.Event()
        self._last = 0.0
        self._thread = threading.Thread(target=self._run, name="estop-udp", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if data.strip() != self._want:
                continue
            self.received += 1
            now = time.monotonic()
            if now - self._last >= MIN_INTERVAL_S:
                self._last = now
                self.released += 1
                try:
                    self.release(f"e-stop (datagram from {addr[0]})")
                except Exception:       # the release must never stop the listener
                    log.exception("e-stop datagram: the release failed")
                    continue
            with contextlib.suppress(OSError):
                self._sock.sendto(self._ack, addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close()


def send(host: str, port: int, rig_id: str, timeout_s: float = 0.5, tries: int = 3) -> bool:
    """Send ``rig_id``'s e-stop datagram to ``host:port``; whether the daemon acknowledged
    it (sent again, up to ``tries`` times, while no ack comes)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s / tries)
        for _ in range(tries):
            try:
                s.sendto(request(rig_id), (host, port))
                data, _ = s.recvfrom(MAX_DATAGRAM)
            except (TimeoutError, ConnectionRefusedError):
                continue
            except OSError:
                return False
            if data.strip() == ack(rig_id):
                return True
    return False
