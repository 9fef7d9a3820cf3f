"""The streams: Zenoh key suffixes, MCAP channels, their JSON schemas, fields with
units, and the flag bits.  Named once here; the daemon, the recorder, the live
view, analysis, calibration, the rider display, the tests and
``docs/data-schema.md`` all read them from this table.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from contract.cdr import Arrays, Layout

# Flag bits of a sample (``flags`` on crank/sample, crank/torque, crank/angle).
FLAG_NO_ENC = 1          # the encoder frame is missing
FLAG_NO_PR = 2           # the right pedal's frame is missing
FLAG_NO_PL = 4           # the left pedal's frame is missing
FLAG_SATURATED = 8       # a force channel at full scale: not a measurement
FLAG_ENC_GLITCH = 16     # the encoder reading jumped implausibly: angle nulled
FLAG_STUCK = 32          # a pedal's forces repeat bit for bit: stuck channel
FLAG_MISSING = FLAG_NO_ENC | FLAG_NO_PR | FLAG_NO_PL
FLAGS = {"no_encoder": FLAG_NO_ENC, "no_pedal_r": FLAG_NO_PR, "no_pedal_l": FLAG_NO_PL,
         "saturated": FLAG_SATURATED, "encoder_glitch": FLAG_ENC_GLITCH, "stuck": FLAG_STUCK}


def key(rig_id: str, suffix: str = "") -> str:
    """``ergorig/<rig>/<suffix>``: the one place rig keys are built."""
    return f"ergorig/{rig_id}/{suffix}" if suffix else f"ergorig/{rig_id}"


def rig_wildcard(rig_id: str, prefix: str = "") -> str:
    """Every key of one rig (``ergorig/<rig>/**``), or under ``prefix`` of it
    (``crank`` → ``ergorig/<rig>/crank/**``)."""
    return f"ergorig/{rig_id}/{prefix}/**" if prefix else f"ergorig/{rig_id}/**"


CRANK = "crank"          # the prefix of every crank stream


@dataclass(frozen=True)
class Stream:
    """One stream: published on ``ergorig/<rig>/<suffix>`` (if ``suffix``), recorded
    on ``channel`` (if given), with its JSON ``schema``; ``fields`` name → unit."""

    suffix: str | None
    channel: str | None
    schema: dict[str, Any]
    fields: dict[str, str] = field(default_factory=dict)
    flags: tuple[str, ...] = ()     # which FLAGS can be set on it
    live: bool = False    # published sample by sample by the daemon's low-latency path
    # Recorded as ROS 2 CDR messages of this layout (one per sample; contract.cdr),
    # rather than as JSON.
    cdr: Layout | Arrays | None = None

    @property
    def topic(self) -> str:
        """The key suffix (a stream that is published)."""
        assert self.suffix is not None, f"{self.channel} is recorded, not published"
        return self.suffix

    @property
    def ch(self) -> str:
        """The MCAP channel (a stream that is recorded)."""
        assert self.channel is not None, f"{self.suffix} is published, not recorded"
        return self.channel

    def key(self, rig_id: str) -> str:
        return key(rig_id, self.topic)

    @property
    def message_encoding(self) -> str:
        """The recorded messages' encoding (MCAP's ``message_encoding``)."""
        return "json" if self.cdr is None else "cdr"

    def mcap_schema(self) -> tuple[str, str, bytes]:
        """The recorded channel's schema: (name, encoding, data), as written by the
        recorder and rebuilt by ``recover``."""
        if self.cdr is not None:
            return self.cdr.name, "ros2msg", self.cdr.msgdef()
        return (self.ch.strip("/").replace("/", "."), "jsonschema",
                json.dumps(self.schema, separators=(",", ":"), ensure_ascii=False).encode())


_FLAGS_FIELD = {"type": "integer", "description": "bit0 encoder, bit1 right pedal, bit2 left "
                                                 "pedal frame missing; bit3 force saturated; "
                                                 "bit4 encoder glitch; bit5 stuck channel"}
_SAMPLE = {
    "type": "object",
    "properties": {
        "seq": {"type": "integer", "description": "1 kHz sample counter since the session start"},
        "t": {"type": "number", "description": "s since the session's first sample"},
        "value": {"type": ["number", "null"]},
        "flags": _FLAGS_FIELD,
    },
    "required": ["seq", "t", "value"],
}


def _with(unit: str, extra: dict | None = None) -> dict:
    s = json.loads(json.dumps(_SAMPLE))
    s["properties"]["value"]["description"] = unit
    if extra:
        s["properties"].update(extra)
    return s


_ALL_FLAGS = tuple(FLAGS)
_PEDALS_SCHEMA = {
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
}

_PEDAL_FIELDS = {f"{q}_{side}{u}": unit for side in ("r", "l") for q, u, unit in
                 (("normal", "_N", "N"), ("tangential", "_N", "N"), ("angle", "_deg", "deg"))}
_SAMPLE_SCHEMA = {
    "type": "object",
    "description": "one 1 kHz sample: crank torque and angle, both pedals' forces and angles "
                   "(after tare), and its flags, together (as ROS JointState holds position, "
                   "velocity and effort); on Zenoh the same fields as equal-length lists",
    "properties": {
        "seq": {"type": "integer", "description": "1 kHz sample counter since the session start"},
        "t": {"type": "number", "description": "s since the session's first sample"},
        "torque": {"type": ["number", "null"], "description": "bilateral crank torque, N m"},
        "angle": {"type": ["number", "null"],
                  "description": "crank angle from TDC, deg, [0, 360); null if glitched"},
        "flags": _FLAGS_FIELD,
        **{k: {"type": ["number", "null"], "description": u} for k, u in _PEDAL_FIELDS.items()},
        "status_r": {"type": "integer", "description": "right dynamometer status, -1 missing"},
        "status_l": {"type": "integer", "description": "left dynamometer status, -1 missing"},
        "t_rx": {"type": "number", "description": "Zenoh only: wall time, s, when the sample's "
                                                  "first frame arrived"},
    },
    "required": ["seq", "t", "torque", "angle", "flags"],
}

# Recorded once per sample on /crank/sample; published sample by sample by the live path
# (seq, t, torque, angle, flags, t_rx), or per slice with every field when it is off.
CRANK_SAMPLE = Stream("crank/sample", "/crank/sample", _SAMPLE_SCHEMA,
                      {"torque": "N m", "angle": "deg", **_PEDAL_FIELDS, "t_rx": "s (wall clock)"},
                      _ALL_FLAGS, live=True, cdr=Layout("ergorig/msg/CrankSample", (
                          ("seq", "int64"), ("t", "float64"), ("torque", "float64"),
                          ("angle", "float64"), *((k, "float64") for k in _PEDAL_FIELDS),
                          ("flags", "uint32"), ("status_r", "int32"), ("status_l", "int32"))).register())
# The complete, flagged streams on Zenoh, one slice (100 ms) late; in a recording they
# are /crank/sample's fields.
CRANK_TORQUE = Stream("crank/torque", None, _with("bilateral crank torque, N m"),
                      {"value": "N m"}, _ALL_FLAGS)
CRANK_ANGLE = Stream("crank/angle", None,
                     _with("crank angle from TDC, deg, [0, 360)"), {"value": "deg"}, _ALL_FLAGS)
CRANK_RESIDUAL = Stream("crank/residual", "/crank/residual",
                        _with("crank-angle residual, deg", {"cycle": {"type": "integer"}}),
                        {"value": "deg"}, cdr=Layout("ergorig/msg/CrankResidual", (
                            ("seq", "int64"), ("t", "float64"), ("value", "float64"),
                            ("cycle", "int64"))).register())
CRANK_CADENCE = Stream("crank/cadence", "/crank/cadence",
                       _with("cadence of the completed cycle, rpm",
                             {"cycle": {"type": "integer"}}), {"value": "rpm"})
LOAD_T_EFF = Stream("load/t_eff", "/load/t_eff",
                    _with("effective resistance torque from the calibrated potentiometer, N m",
                          {"pot_V": {"type": "number"}}), {"value": "N m", "pot_V": "V"},
                    cdr=Layout("ergorig/msg/LoadTEff", (
                        ("seq", "int64"), ("t", "float64"), ("value", "float64"),
                        ("pot_V", "float64"))).register())
PEDALS = Stream("pedals", None, _PEDALS_SCHEMA, _PEDAL_FIELDS)
STATUS = Stream("status", "/status", {"type": "object", "description": "daemon counters and "
                                      "state"})
EVENTS = Stream(None, "/events", {"type": "object", "description": "state changes and "
                                  "operator marks"})
CONTROL_BRAKE = Stream("control/brake", "/control/brake", {
    "type": "object",
    "description": "every brake command the daemon sent (road-load control)",
    "properties": {
        "t": {"type": "number", "description": "s, session time of the pot sample"},
        "position_pct": {"type": "number"}, "mode": {"type": "integer",
                                                    "description": "0 release, 1 position"},
        "target_Nm": {"type": ["number", "null"]}, "measured_Nm": {"type": ["number", "null"]},
        "reason": {"type": "string"},
    },
}, {"position_pct": "%", "target_Nm": "N m", "measured_Nm": "N m"})
CAN_FRAMES_CDR = Arrays("ergorig/msg/CanFrames", (
    ("timestamp", "float64"), ("id", "uint32"), ("extended", "bool"), ("dlc", "uint8"),
    ("data", "uint8"), ("error", "bool")), width=(("data", 8),)).register()
CAN_FRAMES = Stream(None, "/can/frames", {
    "type": "object",
    "description": "raw CAN frames of one processing slice, as equal-length arrays "
                   "(JSON in recordings made before 2026-12-17's CDR: data as hex strings)",
    "properties": {
        "timestamp": {"type": "array", "items": {"type": "number"},
                      "description": "adapter timestamp, s"},
        "id": {"type": "array", "items": {"type": "integer"}},
        "extended": {"type": "array", "items": {"type": "boolean"}},
        "dlc": {"type": "array", "items": {"type": "integer"}},
        "data": {"type": "array", "items": {"type": "integer"},
                 "description": "8 bytes a frame, zero past its dlc"},
        "error": {"type": "array", "items": {"type": "boolean"}},
    },
}, cdr=CAN_FRAMES_CDR)
# The model monitor's (docs/monitor.md), published and recorded by the daemon that
# hosts it: one object per judged crank cycle, and one per event and per diagnosis.
MODEL_MISMATCH = Stream("model/mismatch", "/model/mismatch", {
    "type": "object",
    "description": "one crank cycle against the nominal model and its reference",
    "properties": {
        "cycle": {"type": "integer"}, "t_start": {"type": "number"},
        "t_end": {"type": "number", "description": "s, session time"},
        "cadence_rpm": {"type": "number"},
        "rms_deg": {"type": "number", "description": "mismatch against the model, deg"},
        "change_deg": {"type": ["number", "null"],
                       "description": "against the reference's; null while it is learnt"},
        "floor_deg": {"type": ["number", "null"]}, "threshold_deg": {"type": ["number", "null"]},
        "balance_Nm": {"type": "number"}, "above": {"type": "boolean"},
        "harmonics_deg": {"type": "array", "items": {"type": "number"}},
    },
}, {"rms_deg": "deg", "change_deg": "deg", "floor_deg": "deg", "threshold_deg": "deg",
    "balance_Nm": "N m", "cadence_rpm": "rpm"})
MODEL_EVENTS = Stream("model/events", "/model/events", {
    "type": "object",
    "description": "the rig left its model (kind mismatch), came back (within), or what "
                   "changed (diagnosis); each with a description",
    "properties": {
        "kind": {"type": "string", "enum": ["mismatch", "within", "diagnosis"]},
        "t": {"type": "number", "description": "s, session time"},
        "began_s": {"type": "number"}, "description": {"type": "string"},
    },
})
CONTROL = "control"      # the control session's keys: ergorig/<rig>/control/<command>

STREAMS = (CRANK_SAMPLE, PEDALS, CRANK_TORQUE, CRANK_ANGLE, CRANK_RESIDUAL, CRANK_CADENCE,
           LOAD_T_EFF, STATUS, EVENTS, CONTROL_BRAKE, CAN_FRAMES, MODEL_MISMATCH, MODEL_EVENTS)
# The data the daemon publishes in batches or per sample (not status or control).
DATA_TOPICS = tuple(s.suffix for s in (CRANK_SAMPLE, PEDALS, CRANK_TORQUE, CRANK_ANGLE,
                                       CRANK_RESIDUAL, CRANK_CADENCE, LOAD_T_EFF)
                    if s.suffix is not None)
# MCAP channel → JSON schema, for the recorder and the live view (which sends JSON).
SCHEMAS: dict[str, dict] = {s.channel: s.schema for s in STREAMS if s.channel is not None}
# MCAP channel → CDR layout, for the per-sample channels (one ROS 2 message a row).
CDR_LAYOUTS: dict[str, Layout] = {s.channel: s.cdr for s in STREAMS
                                  if s.channel is not None and isinstance(s.cdr, Layout)}


# Recordings made before /crank/sample (2026-12-17) hold these channels instead; the
# readers take either.
LEGACY_CHANNELS = {"torque": "/crank/torque", "angle": "/crank/angle", "pedals": "/pedals"}


def by_suffix(suffix: str) -> Stream:
    for s in STREAMS:
        if s.suffix == suffix:
            return s
    raise KeyError(suffix)
