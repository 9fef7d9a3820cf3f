"""``ergorig bus-server`` — a python-can-remote server on loopback.

Cross-process CAN on a machine without kernel vcan: the simulator and the
daemon both connect with ``interface: remote``, ``channel:
ws://127.0.0.1:54701/``.  It binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import argparse
import logging

from ergorig.cli_util import OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bus-server", help="python-can-remote server on 127.0.0.1",
                       description="Serve a python-can bus over WebSocket for cross-process use "
                                   "(the backing bus is an in-process virtual channel).")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=54701)
    p.add_argument("--interface", default="virtual")
    p.add_argument("--channel", default="ergorig")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from can_remote.server import RemoteServer

    logging.getLogger("can_remote").setLevel(logging.WARNING)
    server = RemoteServer(args.host, args.port, bustype=args.interface, channel=args.channel)
    print(f"serving {args.interface}:{args.channel} on ws://{args.host}:{args.port}/", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return OK
