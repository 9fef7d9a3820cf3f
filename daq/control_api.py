"""Control requests over Zenoh: ``ergorig/<rig>/control/<command>``.

Stage: control (its input).  Thread ownership: handlers run on Zenoh's threads and
reach the daemon only through its locked command methods.

The daemon answers Zenoh *queries* (``get``) on a separate, authenticated
session (:class:`daq.config.ControlApiConfig`).  Each request is validated;
the reply is JSON ``{"accepted": bool, "reason": str, "control": {...}}``.
Every request, accepted or refused, is an event in the recording and on
``status``.

| command | payload | effect |
|---|---|---|
| ``setpoint`` | ``{"T_Eff_Nm": 18.0}`` (0–100, or null for the scenario) | fixed T_Eff target |
| ``scenario`` | the ``control.scenario`` keys (``gear``, ``model``, ``grade``...) | the road to emulate |
| ``estop`` | — | release the brake now (latched) |
| ``resume`` | — | leave a latched release |
| ``mark`` | ``{"label": "sprint 1"}`` | an operator mark in the recording |
| ``inertia`` | ``{"I_Eff_target": 60.0}`` (0–500 kg·m²) | the servo's emulated inertia |
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
import zenoh
from pydantic import ValidationError

from contract import streams as S
from contract.errors import ConfigError, ErgorigError
from daq.config import ControlApiConfig
from daq.publisher import NO_SCOUTING, hardened_transport

log = logging.getLogger(__name__)
COMMANDS = ("setpoint", "scenario", "estop", "resume", "mark", "inertia")
#: A request's payload is refused unread beyond this: the longest real one (a scenario,
#: a 200-character mark) is a few hundred bytes, and parsing 50 MiB held the GIL for
#: 106 ms, a gap in the live stream that tripped the brake's watchdog.
MAX_REQUEST_BYTES = 4096


def _password(users_file: str, user: str) -> str:
    # Plaintext passwords: refused unless only the owner (and its group) can read them.
    try:
        mode = Path(users_file).stat().st_mode & 0o777
    except OSError as e:
        raise ConfigError(f"{users_file} [control_api.users_file]: cannot read: {e}") from None
    if mode & 0o037:
        raise ConfigError(f"{users_file} [control_api.users_file]: mode {mode:04o} lets other "
                          "users read (or anyone write) plaintext passwords; "
                          f"`chmod 0640 {users_file}` (or 0600)")
    try:
        lines = Path(users_file).read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise ConfigError(f"{users_file} [control_api.users_file]: cannot read: {e}") from None
    for ln in lines:
        u, sep, pw = ln.strip().partition(":")
        if sep and u == user:
            return pw
    raise ConfigError(f"{users_file} [control_api.daemon_user]: no line for {user!r} "
                      "(expected `user:password` lines)")


def server_config(cfg: ControlApiConfig, rig_id: str) -> zenoh.Config:
    """The control session's Zenoh config: usrpwd authentication, ACL, loopback."""
    if cfg.config_file:
        try:
            return zenoh.Config.from_file(cfg.config_file)
        except Exception as e:
            raise ConfigError(f"{cfg.config_file} [control_api.config_file]: {e}") from None
    if not cfg.users_file:
        raise ConfigError("control_api.users_file: control over Zenoh needs authentication "
                          "(a usrpwd dictionary file); it is never open to anyone")
    ke = S.key(rig_id, f"{S.CONTROL}/**")
    conf = {
        "mode": "peer",
        "listen": {"endpoints": cfg.listen},
        "scouting": NO_SCOUTING,
        "transport": {**hardened_transport(), "auth": {"usrpwd": {
            "user": cfg.daemon_user, "password": _password(cfg.users_file, cfg.daemon_user),
            "dictionary_file": str(Path(cfg.users_file).resolve())}}},
        "access_control": {
            "enabled": True, "default_permission": "deny",
            "rules": [
                {"id": "control-query", "messages": ["query"], "flows": ["ingress"],
                 "permission": "allow", "key_exprs": [ke]},
                {"id": "control-reply", "messages": ["reply"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [ke]},
                {"id": "advertise", "messages": ["declare_queryable"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [ke]}],
            "subjects": [{"id": "operators", "usernames": cfg.operators}, {"id": "anyone"}],
            "policies": [{"rules": ["control-query", "control-reply"], "subjects": ["operators"]},
                         {"rules": ["advertise"], "subjects": ["anyone"]}]},
    }
    try:
        return zenoh.Config.from_json5(json.dumps(conf))
    except Exception as e:
        raise ConfigError(f"control_api: invalid Zenoh configuration: {e}") from None


def client_config(connect: str, user: str | None, password: str | None,
                  tls: TlsFiles | None = None) -> zenoh.Config:
    """A control client: user/password, or (``tls``, on a ``tls/`` endpoint) the lab
    CA and this operator's certificate and key, for mTLS (deploy/zenoh/README.md)."""
    conf: dict[str, Any] = {"mode": "client", "connect": {"endpoints": [connect]},
                            "scouting": {"multicast": {"enabled": False}}}
    transport: dict[str, Any] = {}
    if user:
        transport["auth"] = {"usrpwd": {"user": user, "password": password or ""}}
    if tls is not None:
        if not connect.startswith("tls/"):
            raise ConfigError(f"--connect {connect}: certificates need a tls/ endpoint "
                              "(e.g. tls/127.0.0.1:7448)")
        link: dict[str, Any] = {"root_ca_certificate": tls.ca, "verify_name_on_connect": True}
        if tls.cert or tls.key:
            if not (tls.cert and tls.key):
                raise ConfigError("--tls-cert and --tls-key go together (mTLS: this "
                                  "operator's certificate and its private key)")
            link.update(connect_certificate=tls.cert, connect_private_key=tls.key,
                        enable_mtls=True)
        for what, f in (("--tls-ca", tls.ca), ("--tls-cert", tls.cert), ("--tls-key", tls.key)):
            if f and not Path(f).is_file():
                raise ConfigError(f"{what} {f}: no such file")
        transport["link"] = {"tls": link}
    if transport:
        conf["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(conf))


def behind_guard(conf: zenoh.Config) -> tuple[zenoh.Config, list[tuple[str, int, int]]]:
    """The control session moved to private loopback ports, each behind a
    :class:`daq.guard.ControlGuard` on the endpoint it was to listen on: the config, and
    the (host, port, private port) of each guard to start."""
    from daq.guard import free_loopback_port

    endpoints = json.loads(conf.get_json("listen/endpoints"))
    inner, fronts = [], []
    for ep in endpoints:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if proto in ("tcp", "tls") and port.isdigit():
            private = free_loopback_port()
            inner.append(f"{proto}/127.0.0.1:{private}")
            fronts.append((host.strip("[]"), int(port), private))
        else:
            inner.append(ep)
    conf.insert_json5("listen/endpoints", json.dumps(inner))
    return conf, fronts


@contextlib.contextmanager
def control_session(cfg: ControlApiConfig, rig_id: str, daemon: Any) -> Iterator[ControlServer]:
    """The daemon's control session, answering behind a guard on each endpoint
    (:mod:`daq.guard`); the guards' counts are the status's ``control_guard``."""
    from daq.guard import ControlGuard

    conf, fronts = behind_guard(server_config(cfg, rig_id))
    try:
        session = zenoh.open(conf)
    except Exception as e:
        raise ConfigError(f"control_api: cannot open the control session on "
                          f"{cfg.listen}: {e}") from None
    with contextlib.ExitStack() as stack:
        stack.callback(session.close)
        server = ControlServer(session, rig_id, daemon)
        stack.callback(server.close)
        guards = []
        for host, port, private in fronts:
            try:
                g = ControlGuard(host, port, private)
            except OSError as e:
                raise ConfigError(f"control_api.listen: cannot listen on {host}:{port}: "
                                  f"{e.strerror} (is another daemon there?)") from None
            stack.callback(g.close)
            guards.append(g)

        def counts() -> dict[str, int]:
            out: dict[str, int] = {}
            for g in guards:
                for k, v in g.counts().items():
                    out[k] = out.get(k, 0) + v
            return out

        daemon.status_parts["control_guard"] = counts
        yield server


@dataclass(frozen=True)
class TlsFiles:
    """The lab CA, and this client's certificate and key (PEM files)."""

    ca: str
    cert: str | None = None
    key: str | None = None


class ControlServer:
    """Answers control queries for one daemon (handlers run on Zenoh's threads)."""

    def __init__(self, session: zenoh.Session, rig_id: str, daemon: Any):
        self.daemon = daemon
        self.rig_id = rig_id
        self._lock = threading.Lock()
        self._q = session.declare_queryable(S.key(rig_id, f"{S.CONTROL}/**"), self._on_query)

    def _on_query(self, q: zenoh.Query) -> None:
        cmd = str(q.key_expr).rsplit("/", 1)[-1][:64]
        try:
            size = len(q.payload) if q.payload else 0
            if size > MAX_REQUEST_BYTES:       # refused unread: never parsed, never copied
                raise ConfigError(f"the request is {size} bytes; a control request is at "
                                  f"most {MAX_REQUEST_BYTES}")
            body = orjson.loads(q.payload.to_bytes()) if q.payload else {}
            if not isinstance(body, dict):
                raise ConfigError("the payload must be a JSON object")
            with self._lock:
                self.handle(cmd, body)
            reply = {"accepted": True, "reason": ""}
        except (ErgorigError, ValidationError, orjson.JSONDecodeError, ValueError) as e:
            reply = {"accepted": False, "reason": _reason(e)}
        self.daemon.event("control_request", command=cmd, accepted=reply["accepted"],
                          reason=reply["reason"])
        ctl = self.daemon.control
        reply["control"] = ctl.status() if ctl is not None else {"enabled": False}
        if cmd == "inertia":
            reply["emulation"] = self.daemon.status().get("emulation", {"enabled": False})
        q.reply(q.key_expr, orjson.dumps(reply))

    def handle(self, cmd: str, body: dict[str, Any]) -> None:
        ctl = self.daemon.control
        if cmd not in COMMANDS:
            raise ConfigError(f"unknown command {cmd!r}: expected one of {', '.join(COMMANDS)}")
        if cmd == "mark":
            label = body.get("label", "")
            if not isinstance(label, str) or len(label) > 200:
                raise ConfigError("mark: label must be a string of at most 200 characters")
            self.daemon.event("mark", label=label)
            return
        if cmd == "inertia":        # the servo, whether or not road-load control is on
            _only(body, {"I_Eff_target"})
            v = body.get("I_Eff_target")
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ConfigError(f"inertia: I_Eff_target {v!r} is not a number of kg·m²")
            self.daemon.set_inertia(float(v))
            return
        if ctl is None:
            raise ConfigError("road-load control is not enabled on this rig (control.enabled)")
        if cmd == "estop":
            self.daemon.safety_release("e-stop (control request)")
        elif cmd == "resume":
            self.daemon.resume_control()
        elif cmd == "setpoint":
            _only(body, {"T_Eff_Nm"})
            v = body.get("T_Eff_Nm")
            # A JSON true is not 1 N·m: booleans are refused, as are NaN and infinities.
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not 0 <= v <= 100):
                raise ConfigError(f"setpoint: T_Eff_Nm {v!r} outside 0–100 N·m")
            ctl.set_setpoint(None if v is None else float(v))
        elif cmd == "scenario":
            ctl.set_scenario(body)     # the controller validates its own scenario

    def close(self) -> None:
        self._q.undeclare()


def _only(body: dict[str, Any], keys: set[str]) -> None:
    extra = set(body) - keys
    if extra:
        raise ConfigError(f"unknown keys {sorted(extra)}: expected {sorted(keys)}")


def _reason(e: BaseException) -> str:
    if isinstance(e, ValidationError):
        return "; ".join(f"{'.'.join(str(x) for x in err['loc'])}: {err['msg']}"
                         for err in e.errors())
    return str(e)


def endpoint_listening(endpoint: str, timeout: float = 1.0) -> bool:
    """Whether a TCP (or TLS) Zenoh endpoint accepts a connection at all: tells
    "nothing there" from "there, but refused us"."""
    import socket

    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return True          # not a kind we can probe: let the caller's reason stand
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            return True
    except OSError:
        return False


def request(connect: str, rig_id: str, command: str, body: dict[str, Any] | None,
            user: str | None, password: str | None, timeout: float = 3.0,
            opener: Callable[[zenoh.Config], zenoh.Session] = zenoh.open,
            tls: TlsFiles | None = None) -> dict[str, Any]:
    """Send one control request; the daemon's reply, or why there is none."""
    conf = client_config(connect, user, password, tls)
    try:
        s = opener(conf)
    except Exception as e:
        if not endpoint_listening(connect):
            return {"accepted": False, "reason": f"nothing is listening at {connect} (is the "
                    "daemon running, with control enabled, and is --control its control "
                    "endpoint?)", "refused_by": "network"}
        how = ("--tls-ca/--tls-cert/--tls-key (a certificate the lab CA signed, for the "
               "name in --connect)" if tls is not None else "--user and --password-file")
        return {"accepted": False, "reason": f"{connect} refused the session: {e} (the control "
                f"session refuses a connection without valid credentials: check {how}; it "
                "also refuses an address that connects more often than its rate limit: "
                "wait a second, then retry)",
                "refused_by": "auth"}
    try:
        replies = list(s.get(S.key(rig_id, f"{S.CONTROL}/{command}"),
                             payload=orjson.dumps(body or {}), timeout=timeout))
    finally:
        s.close()
    for r in replies:
        if r.ok is not None:
            out: dict[str, Any] = orjson.loads(r.ok.payload.to_bytes())
            return out
    return {"accepted": False, "reason": f"no reply from rig {rig_id!r} on {connect}: this "
            "identity is not allowed to control it (ACL), or the daemon is not running",
            "refused_by": "acl"}
