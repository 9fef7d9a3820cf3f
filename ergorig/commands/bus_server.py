"""``ergorig bus-server`` — a python-can-remote server on loopback.

Cross-process CAN on a machine without kernel vcan: the simulator and the
daemon both connect with ``interface: remote``, ``channel:
ws://127.0.0.1:54701/``.  It binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import argparse
import logging

from ergorig.cli_util import OK, number


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bus-server", help="python-can-remote server on 127.0.0.1",
                       description="Serve a python-can bus over WebSocket for cross-process use "
                                   "(the backing bus is an in-process virtual channel).")
    p.add_argument("--host", default="127.0.0.1", help="loopback address to listen on "
                   "(127.0.0.0/8 or ::1 only: the server is unauthenticated)")
    p.add_argument("--port", type=number(int, at_least=1, at_most=65535), default=54701,
                   help="TCP port")
    p.add_argument("--interface", default="virtual", help="python-can interface of the "
                   "backing bus (udp_multicast is refused)")
    p.add_argument("--channel", default="ergorig", help="channel of the backing bus")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import ipaddress

    from can_remote.server import RemoteServer

    from contract.errors import ConfigError, LinkError

    try:
        loopback = ipaddress.ip_address(args.host).is_loopback
    except ValueError:
        loopback = args.host == "localhost"
    if not loopback:
        raise ConfigError(f"--host {args.host}: the bus server is unauthenticated and serves "
                          "tests and simulation only; it listens on loopback (127.0.0.1, ::1)")
    if "multicast" in args.interface.lower():
        raise ConfigError(f"--interface {args.interface}: udp_multicast sends off this machine")

    logging.getLogger("can_remote").setLevel(logging.WARNING)
    # python-can's virtual bus stamps a frame as it passes through it.  Here that is
    # when this server gets round to it: on a loaded machine, after a backlog, so a
    # silence of the sender's (an outage) shrinks by the backlog it drained.  Keep the
    # sender's stamp, as an adapter keeps the time a frame was on the wire.
    extra = {"preserve_timestamps": True} if args.interface == "virtual" else {}
    try:
        server = RemoteServer(args.host, args.port, bustype=args.interface,
                              channel=args.channel, **extra)
    except OSError as e:
        raise LinkError(f"--host {args.host} --port {args.port}: cannot listen: {e.strerror} "
                        "(is another bus server running? pick another --port)") from None
    print(f"serving {args.interface}:{args.channel} on ws://{args.host}:{args.port}/", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return OK
