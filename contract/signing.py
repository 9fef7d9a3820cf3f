"""The daemon's signature on what it publishes, and its check by a client.

Every put of the daemon's data session carries, as its Zenoh attachment, 44 bytes:

``b"ERG1"`` · session (8 random bytes, new each run) · counter (u64, big-endian,
one sequence across the session's puts) · the daemon's wall time (u64 ns) ·
HMAC-SHA256 truncated to 16 bytes over all of that, the key expression and the
payload (``key_expr + b"\\0" + payload``), keyed with the rig's data key.

A client holding the key (:class:`Verifier`) accepts a message only if its tag
checks, its counter is beyond the last one accepted on that key in the same
session, and its time is within :data:`MAX_SKEW_S` of the client's clock; a new
session is taken only from a message newer than everything accepted so far.  So a
forger without the key cannot make a message a client accepts, and a recorded
message replayed later, or on another key, is refused.  What is refused is
counted, by reason.

Zenoh's own ``source_info`` is set by the publisher (``put(..., source_info=...)``):
it says who claims to have sent a sample, not who did, and is not checked here.
"""

from __future__ import annotations

import hashlib
import hmac
import itertools
import os
import struct
import threading
import time
from collections import Counter

MAGIC = b"ERG1"
_HEAD = struct.Struct(">4s8sQQ")
TAG_BYTES = 16
ATTACHMENT_BYTES = _HEAD.size + TAG_BYTES
KEY_BYTES = 32
#: How far a message's time may be from the client's clock (the daemon's and a lab
#: client's clocks agree to well under a second with NTP; a message this old is a replay).
MAX_SKEW_S = 30.0


def new_key() -> bytes:
    return os.urandom(KEY_BYTES)


def _tag(key: bytes, head: bytes, key_expr: str, payload: bytes) -> bytes:
    return hmac.digest(key, head + key_expr.encode() + b"\0" + payload, "sha256")[:TAG_BYTES]


class Signer:
    """The daemon's side: one per data session.  Thread-safe (the receive and slice
    threads both publish)."""

    def __init__(self, key: bytes):
        if len(key) < 16:
            raise ValueError("a data key is at least 16 bytes")
        self.key = key
        self.session = os.urandom(8)
        self._counter = itertools.count(1)
        self._lock = threading.Lock()

    def attachment(self, key_expr: str, payload: bytes) -> bytes:
        with self._lock:
            n = next(self._counter)
        head = _HEAD.pack(MAGIC, self.session, n, time.time_ns())
        return head + _tag(self.key, head, key_expr, payload)


class Verifier:
    """A client's side: :meth:`check` says why a message is refused, or None."""

    def __init__(self, key: bytes, max_skew_s: float = MAX_SKEW_S):
        self.key = key
        self.max_skew_ns = int(max_skew_s * 1e9)
        self.session: bytes | None = None
        self.newest_ns = 0
        self.last: dict[str, int] = {}
        self.refused: Counter[str] = Counter()
        self.accepted = 0
        self._lock = threading.Lock()

    def check(self, key_expr: str, payload: bytes, attachment: bytes | None) -> str | None:
        why = self._why(key_expr, payload, attachment)
        with self._lock:
            if why is None:
                self.accepted += 1
            else:
                self.refused[why] += 1
        return why

    def _why(self, key_expr: str, payload: bytes, attachment: bytes | None) -> str | None:
        if not attachment:
            return "unsigned"
        if len(attachment) != ATTACHMENT_BYTES or attachment[:4] != MAGIC:
            return "not a signature of ours"
        head, tag = attachment[:_HEAD.size], attachment[_HEAD.size:]
        if not hmac.compare_digest(tag, _tag(self.key, head, key_expr, payload)):
            return "bad signature"
        _, session, n, t_ns = _HEAD.unpack(head)
        if abs(time.time_ns() - t_ns) > self.max_skew_ns:
            return "stale or from the future"
        with self._lock:
            if session != self.session:
                if t_ns <= self.newest_ns:
                    return "replayed (an older session)"
                self.session, self.last = session, {}
            if n <= self.last.get(key_expr, 0):
                return "replayed"
            self.last[key_expr] = n
            self.newest_ns = max(self.newest_ns, t_ns)
        return None

    def report(self) -> dict[str, object]:
        with self._lock:
            return {"accepted": self.accepted, "refused": dict(self.refused)}


def digest_of(key: bytes) -> str:
    """A key's fingerprint, safe to show: its SHA-256, first 8 bytes, in hex."""
    return hashlib.sha256(key).hexdigest()[:16]
