"""Zenoh key expressions and MCAP channels, with their JSON schemas.

Named once here; the daemon, the tests and the docs (``docs/data-schema.md``)
all refer to these.
"""

from __future__ import annotations

import json

DATA_TOPICS = ("crank/torque", "crank/angle", "crank/residual", "crank/cadence", "load/t_eff")


def key(rig_id: str, topic: str) -> str:
    """``ergorig/<rig>/<topic>``."""
    return f"ergorig/{rig_id}/{topic}"


_SAMPLE = {
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "description": "1 kHz sample counter since the session start"},
        "t": {"type": "number", "description": "s since the session's first sample"},
        "value": {"type": ["number", "null"]},
        "flags": {"type": "integer", "description": "bit0 encoder, bit1 right pedal, bit2 left "
                                                    "pedal frame missing; bit3 force saturated"},
    },
    "required": ["seq", "t", "value"],
}


def _with(unit: str, extra: dict | None = None) -> dict:
    s = json.loads(json.dumps(_SAMPLE))
    s["properties"]["value"]["description"] = unit
    if extra:
        s["properties"].update(extra)
    return s


SCHEMAS: dict[str, dict] = {
    "/crank/torque": _with("bilateral crank torque, N m"),
    "/crank/angle": _with("crank angle from TDC, deg, [0, 360)"),
    "/crank/residual": _with("crank-angle residual, deg", {"cycle": {"type": "integer"}}),
    "/crank/cadence": _with("cadence of the completed cycle, rpm", {"cycle": {"type": "integer"}}),
    "/load/t_eff": _with("effective resistance torque from the calibrated potentiometer, N m",
                         {"pot_V": {"type": "number"}}),
    "/pedal/right": {
        "type": "object",
        "properties": {
            "seq": {"type": "integer"}, "t": {"type": "number"},
            "normal_N": {"type": ["number", "null"]}, "tangential_N": {"type": ["number", "null"]},
            "angle_deg": {"type": ["number", "null"], "description": "pedal angle from the crank arm"},
            "status": {"type": "integer"},
        },
    },
    "/can/frames": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "number", "description": "adapter timestamp, s"},
            "id": {"type": "integer"}, "extended": {"type": "boolean"},
            "dlc": {"type": "integer"}, "data": {"type": "string", "description": "hex"},
            "error": {"type": "boolean"}, "channel": {"type": "string"},
        },
    },
    "/status": {"type": "object", "description": "daemon counters and state"},
    "/events": {"type": "object", "description": "state changes and operator marks"},
}
SCHEMAS["/pedal/left"] = SCHEMAS["/pedal/right"]
