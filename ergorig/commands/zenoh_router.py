"""``ergorig zenoh-router --zenoh-config F`` — a Zenoh router for a multi-rig lab."""

from __future__ import annotations

import argparse
import signal
import threading

from ergorig.cli_util import OK, renamed


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("zenoh-router", help="run a Zenoh router (deploy/zenoh/lab-router.json5)",
                       description="Open a Zenoh session in router mode from a JSON5 config "
                                   "(TLS, mTLS, ACL as in deploy/zenoh/) and keep it up until "
                                   "SIGINT/SIGTERM.  Equivalent to zenohd -c F.")
    p.add_argument("--zenoh-config", required=True, metavar="F", help="Zenoh router config "
                   "(JSON5; deploy/zenoh/)")
    renamed(p, "--config", "--zenoh-config (a Zenoh JSON5 file; --config is a rig config)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from contract.errors import ConfigError, LinkError
    from daq.publisher import zenoh_why

    try:
        conf = zenoh.Config.from_file(args.zenoh_config)
    except Exception as e:
        raise ConfigError(f"{args.zenoh_config}: invalid Zenoh config: {zenoh_why(e)}") from None
    try:
        session = zenoh.open(conf)
    except Exception as e:
        why = zenoh_why(e)
        if "listener" in why or "in use" in why:
            # The config is valid; the machine refused the endpoint (exit 3, not 2).
            raise LinkError(f"{args.zenoh_config}: cannot listen: {why} (is another router "
                            "or daemon already listening there? change listen.endpoints)"
                            ) from None
        raise ConfigError(f"{args.zenoh_config}: cannot start the router: {why}") from None
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    print(f"zenoh router {session.zid()} up ({args.zenoh_config})", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return OK
