# The simulator as its own process, on the python-can-remote server.
preset: road
rig_id: virtual
bus: {interface: remote, channel: "ws://127.0.0.1:54701/"}
rider:
  plan:
    - {rpm: 60, duration_s: 3600}
