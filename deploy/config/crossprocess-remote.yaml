# Daemon side of a cross-process setup on one machine without kernel vcan:
# `ergorig bus-server` (python-can-remote on 127.0.0.1) + `ergorig sim run
# --config deploy/sim/remote.yaml` + this.
rig_id: virtual
bus: {interface: remote, channel: "ws://127.0.0.1:54701/"}
zenoh: {listen: [tcp/127.0.0.1:7447]}
recording: {directory: recordings}
