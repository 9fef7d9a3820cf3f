"""The rig's data key: what the daemon signs its data with (:mod:`contract.signing`),
and where its clients find it.

Part: output (the publisher's).  Thread ownership: called once, at the session's start.

With ``zenoh.data_key_file`` set (a lab: ``/etc/ergorig/data.key``, readable by the
daemon's group), the daemon uses that file, creating it (random, mode 0640) the first
time; every client that should trust the rig's data is given the same file (the rig
config, or ``--data-key``).  Without it, the daemon makes a new key at each start and
writes it, mode 0600, under the user's runtime directory, named by the rig and the data
endpoint it listens on; a client of the same user on the same machine finds it there
from the rig id and the endpoint it connects to.  A key file others may read is refused:
whoever reads it can sign as the daemon.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

from contract import signing
from contract.errors import ConfigError, LinkError


def runtime_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR") or f"/tmp/ergorig-{os.getuid()}"
    return Path(base) / "ergorig"


def runtime_key_path(rig_id: str, endpoint: str) -> Path:
    """Where a daemon without a configured key writes this session's key."""
    return runtime_dir() / f"data-{rig_id}-{re.sub(r'[^A-Za-z0-9]+', '_', endpoint)}.key"


def _read(path: Path, what: str) -> bytes:
    mode = path.stat().st_mode & 0o777
    if mode & 0o007:
        raise ConfigError(f"{path} [{what}]: mode {mode:04o} lets anyone read the rig's data "
                          f"key, and sign as its daemon: `chmod 0640 {path}`")
    key = path.read_bytes()
    if len(key) < 16:
        raise ConfigError(f"{path} [{what}]: {len(key)} bytes; a data key is at least 16 "
                          "(random bytes: delete the file and the daemon makes one)")
    return key


def forget_runtime_key(key: bytes, rig_id: str, endpoints: list[str]) -> None:
    """Remove the session's runtime key files when the daemon stops (each only while it
    still holds this session's key: a daemon started since on the same endpoint keeps
    its own)."""
    for ep in endpoints:
        p = runtime_key_path(rig_id, ep)
        with contextlib.suppress(OSError):
            if p.read_bytes() == key:
                p.unlink()


def daemon_key(data_key_file: str | None, rig_id: str, endpoints: list[str]) -> bytes:
    """The key the daemon signs with: the configured file's (created if missing), or a
    new one written where clients of this user find it for each of ``endpoints``."""
    if data_key_file:
        p = Path(data_key_file)
        if not p.exists():
            with contextlib.suppress(FileExistsError):
                p.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o640)
                with os.fdopen(fd, "wb") as f:
                    f.write(signing.new_key())
        try:
            return _read(p, "zenoh.data_key_file")
        except OSError as e:
            raise ConfigError(f"{p} [zenoh.data_key_file]: {e.strerror}") from None
    key = signing.new_key()
    d = runtime_dir()
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    for ep in endpoints:
        p = runtime_key_path(rig_id, ep)
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key)
        os.replace(tmp, p)
    return key


def client_key(data_key_file: str | None, rig_id: str, endpoint: str) -> bytes:
    """The key a client checks the rig's data with (see the module's docstring)."""
    p = Path(data_key_file) if data_key_file else runtime_key_path(rig_id, endpoint)
    what = "zenoh.data_key_file" if data_key_file else "the daemon's key for this endpoint"
    try:
        return _read(p, what)
    except FileNotFoundError:
        raise LinkError(
            f"{p}: no data key, so rig {rig_id!r}'s data on {endpoint} cannot be told from a "
            "forgery: give the rig's key file (zenoh.data_key_file in the rig config, "
            "--config), or run on the daemon's machine as its user") from None
    except OSError as e:
        raise LinkError(f"{p}: cannot read the data key: {e.strerror}") from None
