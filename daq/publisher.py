"""Zenoh publishing of derived signals.

Stage: output.  Thread ownership: called from the slice thread (batches) and the
receive thread (``crank/sample``); each topic's publisher is declared once.

Defaults are loopback-only and multicast scouting is off (the default
scouting group leaves the machine).  Payloads are JSON, encoding
``application/json``: a batch ``{"seq": [...], "t": [...], "value": [...]}``
(equal-length lists) or, for status, one object.  Data publishers use
congestion control DROP so that a slow subscriber can never stall
acquisition.
"""

from __future__ import annotations

import json
import logging
import re
from typing import Any

import orjson
import zenoh

from contract import signing
from contract import streams as S
from contract.errors import ConfigError, LinkError
from contract.streams import key
from daq.config import ZenohConfig

log = logging.getLogger(__name__)


#: What every ergorig Zenoh session that listens accepts before a peer has finished its
#: handshake (authentication included): at most this many links at once, each for at
#: most this long.  Zenoh's defaults (100 pending for 10 s) let 110 idle TCP connections
#: lock an operator out of the control session for as long as they stay open.  A
#: handshake on a lab network takes milliseconds; a slow TLS one well under a second.
HANDSHAKE_PENDING = 256
HANDSHAKE_TIMEOUT_MS = 1000
MAX_SESSIONS = 128      # transports alive at once: a lab has a handful of subscribers
#: Never on: gossip would tell every peer of every other (a forging peer and a listening
#: one linked around the daemon), and multicast scouting leaves the machine.
NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def hardened_transport() -> dict[str, Any]:
    """The ``transport.unicast`` limits of a listening ergorig session."""
    return {"unicast": {"accept_pending": HANDSHAKE_PENDING,
                        "accept_timeout": HANDSHAKE_TIMEOUT_MS,
                        "max_sessions": MAX_SESSIONS}}


def data_acl(rig_id: str) -> dict[str, Any]:
    """The daemon's data session's access control: anyone may subscribe or query;
    nobody but the daemon itself may put, delete, declare a queryable or reply through it.

    Zenoh applies a rule to a message when the rule's key expression *includes* the
    message's (``nodes_including`` in its policy decision point), so a rule on
    ``ergorig/<rig>/**`` misses a put on ``ergorig/*/crank/sample`` or ``**``, which
    still reaches every subscriber on the rig's keys.  The only key expression that
    includes every one that intersects the rig's keys is ``**``: nothing arriving from
    another session may write through the daemon's, on any key.  The rules act on
    ingress, so the daemon's own puts (local) go out.  Control has its own
    authenticated session (:func:`daq.control_api.server_config`); ``rig_id`` names
    the rule."""
    return {
        "enabled": True, "default_permission": "allow",
        "rules": [{"id": f"only-the-daemon-writes-{rig_id}", "permission": "deny",
                   "flows": ["ingress"],
                   "messages": ["put", "delete", "declare_queryable", "reply"],
                   "key_exprs": ["**"]}],
        "subjects": [{"id": "anyone"}],
        "policies": [{"rules": [f"only-the-daemon-writes-{rig_id}"], "subjects": ["anyone"]}],
    }


def zenoh_config(cfg: ZenohConfig, listen: list[str] | None = None,
                 rig_id: str | None = None) -> zenoh.Config:
    """Build a zenoh Config from ours (``config_file`` wins if given).

    ``rig_id`` marks the daemon's own data session: it gets :func:`data_acl`, also
    under a ``config_file`` that enables no access control of its own."""
    if cfg.config_file:
        try:
            conf_ = zenoh.Config.from_file(cfg.config_file)
            if rig_id is not None and \
                    json.loads(conf_.get_json("access_control/enabled")) is not True:
                conf_.insert_json5("access_control", json.dumps(data_acl(rig_id)))
            return conf_
        except Exception as e:  # zenoh raises its own ZError
            raise ConfigError(f"{cfg.config_file}: invalid zenoh config: {zenoh_why(e)}") from None
    conf: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting": {"multicast": {"enabled": cfg.multicast_scouting},
                     "gossip": {"enabled": False}},
    }
    eps = listen if listen is not None else cfg.listen
    if eps:
        conf["listen"] = {"endpoints": eps}
        conf["transport"] = hardened_transport()
    if cfg.connect:
        conf["connect"] = {"endpoints": cfg.connect}
    if rig_id is not None:
        conf["access_control"] = data_acl(rig_id)
    try:
        return zenoh.Config.from_json5(json.dumps(conf))
    except Exception as e:
        raise ConfigError(f"zenoh configuration {conf}: {e}") from None


def zenoh_why(e: BaseException) -> str:
    """Zenoh's error text without the Rust source paths it appends."""
    return re.sub(r" at /\S+\.rs:\d+|[][]", "", str(e)).rstrip(". ")


def open_session(cfg: ZenohConfig, listen: list[str] | None = None,
                 rig_id: str | None = None) -> zenoh.Session:
    """A Zenoh session; ``rig_id`` for the daemon's own data session (:func:`data_acl`)."""
    try:
        return zenoh.open(zenoh_config(cfg, listen, rig_id))
    except ConfigError:
        raise
    except Exception as e:
        eps = listen if listen is not None else cfg.listen
        if eps:
            raise LinkError(f"cannot listen on Zenoh endpoint {', '.join(eps)}: {zenoh_why(e)} (is another "
                            "daemon or router already listening there? pick another: "
                            "--zenoh-listen, or zenoh.listen in the rig config)") from None
        raise LinkError(f"cannot reach Zenoh endpoint {', '.join(cfg.connect) or '(none)'}: {zenoh_why(e)} "
                        "(is the daemon running, and is --connect its endpoint?)") from None


class Publisher:
    """Declares one publisher per topic and puts JSON batches, each signed by
    ``signer`` (:mod:`contract.signing`: the signature is the put's attachment, so the
    payloads stay what any subscriber reads)."""

    def __init__(self, session: zenoh.Session, rig_id: str,
                 signer: signing.Signer | None = None):
        self.session = session
        self.rig_id = rig_id
        self.signer = signer
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._keys: dict[str, str] = {}
        self.puts = 0

    def _pub(self, topic: str) -> zenoh.Publisher:
        p = self._pubs.get(topic)
        if p is None:
            data = topic != S.STATUS.topic
            # Not "express": measured side by side (ergorig bench), Zenoh's own
            # transmission queue costs less CPU at the same latency (p50 ≈ 0.2 ms).
            p = self.session.declare_publisher(
                key(self.rig_id, topic), encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP if data
                else zenoh.CongestionControl.BLOCK)
            self._pubs[topic] = p
            self._keys[topic] = key(self.rig_id, topic)
        return p

    def put_batch(self, topic: str, fields: dict[str, Any]) -> None:
        """Put one batch; numpy arrays are serialised natively, NaN becomes null."""
        self._put(topic, orjson.dumps(fields, option=orjson.OPT_SERIALIZE_NUMPY))

    def put_json(self, topic: str, obj: dict[str, Any]) -> None:
        self._put(topic, orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY))

    def _put(self, topic: str, payload: bytes) -> None:
        pub = self._pub(topic)
        if self.signer is None:
            pub.put(payload)
        else:
            pub.put(payload, attachment=self.signer.attachment(self._keys[topic], payload))
        self.puts += 1

    def close(self) -> None:
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:  # already closed with the session
                log.debug("publisher undeclare failed", exc_info=True)
        self._pubs.clear()
