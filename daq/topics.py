"""Zenoh key expressions and MCAP channels, with their JSON schemas.

Named once here; the daemon, the tests and the docs (``docs/data-schema.md``)
all refer to these.
"""

from __future__ import annotations

import json

DATA_TOPICS = ("crank/sample", "pedals", "crank/torque", "crank/angle", "crank/residual",
               "crank/cadence", "load/t_eff")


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
    "/pedals": {
        "type": "object",
        "description": "both pedal dynamometers of one sample (after tare); _r right, _l left",
        "properties": {
            "seq": {"type": "integer"}, "t": {"type": "number"},
            **{f"{q}_{side}{u}": {"type": ["number", "null"], "description": d}
               for side in ("r", "l")
               for q, u, d in (("normal", "_N", "force normal to the pedal surface, N"),
                               ("tangential", "_N", "force along the pedal, N"),
                               ("angle", "_deg", "pedal angle from the crank arm, deg"))},
            "status_r": {"type": "integer"}, "status_l": {"type": "integer"},
        },
    },
    "/can/frames": {
        "type": "object",
        "description": "raw CAN frames of one processing slice, as equal-length arrays",
        "properties": {
            "timestamp": {"type": "array", "items": {"type": "number"},
                          "description": "adapter timestamp, s"},
            "id": {"type": "array", "items": {"type": "integer"}},
            "extended": {"type": "array", "items": {"type": "boolean"}},
            "dlc": {"type": "array", "items": {"type": "integer"}},
            "data": {"type": "array", "items": {"type": "string"}, "description": "hex"},
            "error": {"type": "array", "items": {"type": "boolean"}},
        },
    },
    "/control/brake": {
        "type": "object",
        "description": "every brake command the daemon sent (road-load control)",
        "properties": {
            "t": {"type": "number", "description": "s, session time of the pot sample"},
            "position_pct": {"type": "number"}, "mode": {"type": "integer",
                                                        "description": "0 release, 1 position"},
            "target_Nm": {"type": ["number", "null"]}, "measured_Nm": {"type": ["number", "null"]},
            "reason": {"type": "string"},
        },
    },
    "/status": {"type": "object", "description": "daemon counters and state"},
    "/events": {"type": "object", "description": "state changes and operator marks"},
}
