"""Typed configuration of the acquisition daemon (its sections of ``rig.yaml``).

Stage: none (read once at start-up).  Thread ownership: immutable models.

Loaded with :func:`contract.config.load_config`; environment overrides use
the prefix ``ERGORIG_`` (``ERGORIG_ZENOH__LISTEN='[tcp/127.0.0.1:7448]'``).
Every key is documented in ``docs/configuration.md``.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator

from contract import paper
from contract.config import StrictModel
from contract.drive import PAPER_ROAD, NominalDrive
from contract.limits import MAX_CRANK_LENGTH_M
from pipeline.monitor import MonitorSettings

ENV_PREFIX = "ERGORIG_"


# An id that becomes part of a file name (subject, condition): no separators, no
# spaces; the CLI's --subject/--condition use the same pattern (and refuse "..").
ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}"


class BusConfig(StrictModel):
    interface: Literal["socketcan", "virtual", "remote", "pcan", "kvaser", "slcan", "gs_usb"] = "virtual"
    channel: str = "ergorig"
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000)
    options: dict[str, Any] = Field(default_factory=dict,
                                    description="extra keyword arguments for can.Bus (never "
                                                "the interface, channel or bitrate)")
    send_status: bool = Field(True, description="broadcast NODE_STATUS (0x780) at 1 Hz")

    @field_validator("options")
    @classmethod
    def _options_cannot_override(cls, v: dict[str, Any]) -> dict[str, Any]:
        # can.Bus takes interface/bustype/channel/bitrate as keywords too: an option
        # must never change what the typed fields say (udp_multicast stays out).
        clash = sorted(k for k in v if k.lower() in ("interface", "bustype", "channel",
                                                    "bitrate", "context"))
        if clash:
            raise ValueError(f"options {clash}: the bus's interface, channel and bitrate are "
                             "set by bus.interface, bus.channel and bus.bitrate, not options")
        return v



class ZenohConfig(StrictModel):
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = Field(False, description="off: its default group leaves the machine")
    config_file: str | None = Field(None, description="a full zenoh JSON5 config; wins over the above")
    data_key_file: str | None = Field(None, description="the key the daemon signs its data "
                                      "with, shared with the clients that check it (created, "
                                      "mode 0640, if missing); none: a new key each run, "
                                      "in the user's runtime directory (docs/security.md)")
    enabled: bool = True


class RecordingConfig(StrictModel):
    directory: str = "recordings"
    enabled: bool = True
    chunk_size: int = Field(256 * 1024, ge=4096, le=64 * 1024 * 1024)
    flush_interval_s: float = Field(0.5, gt=0.05, le=10.0,
                                    description="a crash loses at most about this much "
                                    "and one slice (benchmarks/kill9_loss.py)")
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    subject: str = Field("", pattern=f"^({ID_PATTERN})?$")
    condition: str = Field("", pattern=f"^({ID_PATTERN})?$")
    filename: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]{1,120}$", description="exact "
                                 "file stem (a study session names its trials); never overwrites")
    extra: dict[str, str] = Field(default_factory=dict, description="more metadata (study, "
                                  "trial, protocol hash, operator notes)")


class CalibrationRef(StrictModel):
    file: str | None = None
    max_age_days: float = Field(180.0, gt=0, le=3650)


class ControlApiConfig(StrictModel):
    """Changing scenarios and setpoints over Zenoh, for authenticated operators only.

    A second Zenoh session, separate from the data session (whose topics stay
    readable without credentials), listens here with user/password
    authentication and an access-control list: only ``operators`` may query
    ``ergorig/<rig>/control/**``.  A session without valid credentials cannot
    connect at all.
    """

    enabled: bool = False
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7448"])
    users_file: str | None = Field(None, description="Zenoh usrpwd dictionary: `user:password` "
                                   "lines; must hold daemon_user too")
    daemon_user: str = "ergorig-daemon"
    operators: list[str] = Field(default_factory=lambda: ["operator"], min_length=1)
    config_file: str | None = Field(None, description="a full Zenoh JSON5 config (e.g. TLS "
                                    "with mTLS identities, deploy/zenoh/); wins over the above")


class EstopConfig(StrictModel):
    """The e-stop datagram (:mod:`daq.estop`): a brake release that needs no session,
    listened for while road-load control is on."""

    enabled: bool = True
    host: str = Field("127.0.0.1", description="bind address; loopback unless everyone on "
                      "a lab network may stop a session")
    port: int = Field(7449, ge=0, le=65535, description="UDP; 0 picks a free port")


class LiveViewConfig(StrictModel):
    """A Foxglove WebSocket server for the operator (docs/lab-guide.md)."""

    enabled: bool = False
    host: str = Field("127.0.0.1", description="bind address; loopback unless a lab network "
                      "needs it")
    port: int = Field(8765, ge=0, le=65535, description="0 picks a free port")
    rate_hz: float = Field(50.0, gt=0, le=1000, description="decimated rate of the 1 kHz signals")


#: The monitor's own defaults, the one home of its numbers.
_MONITOR = MonitorSettings()


class MonitorConfig(StrictModel):
    """The model monitor beside the daemon (docs/monitor.md), in a worker process of
    its own; ``--monitor`` on ``daq run`` and ``virtual-rig`` turns it on."""

    enabled: bool = False
    reference_cycles: int = Field(_MONITOR.reference_cycles, ge=5, le=10_000,
                                  description="cycles that set the reference, from the "
                                  "start of the session")
    window_cycles: int = Field(_MONITOR.window_cycles, ge=1, le=20,
                               description="cycles simulated together")
    consecutive: int = Field(_MONITOR.consecutive, ge=1, le=100, description="cycles above "
                             "the floor in a row that raise an event")
    finish_s: float = Field(60.0, ge=1.0, le=3600.0, description="how long the daemon waits "
                            "at its stop for the worker to judge what it was sent (s); the "
                            "worker runs at a lower priority, so a busy machine needs longer")

    def settings(self) -> MonitorSettings:
        """The monitor's settings: these three from the file, the rest its own."""
        return MonitorSettings(reference_cycles=self.reference_cycles,
                               window_cycles=self.window_cycles,
                               consecutive=self.consecutive)


class DaqConfig(StrictModel):
    """The daemon's part of ``rig.yaml`` (the whole file is :class:`rig.config.RigConfig`:
    this and the road-load control, the ergometer and the emulation sections)."""

    rig_id: str = Field("virtual", pattern=r"^[A-Za-z0-9_-]{1,32}$")
    crank_length_m: float = Field(paper.CRANK_LENGTH_M, gt=0.1, le=MAX_CRANK_LENGTH_M)
    tdc_offset_deg: float = Field(0.0, ge=-180, le=180,
                                  description="encoder reading at true TDC (calibrate tdc)")
    sample_rate_hz: float = Field(1000.0, gt=0, le=10_000)
    reorder_window: int = Field(20, ge=1, le=1000, description="samples to wait for a late frame")
    heartbeat_timeout_s: float = Field(0.5, gt=0, le=60)
    status_interval_s: float = Field(1.0, gt=0.05, le=60)
    slice_s: float = Field(0.1, ge=0, le=1.0,
                           description="batches are gathered this long for the vectorised path")
    live_path: bool = Field(True, description="publish each complete sample's torque and angle "
                                              "at once (else once per slice)")
    bus: BusConfig = BusConfig()
    zenoh: ZenohConfig = ZenohConfig()
    recording: RecordingConfig = RecordingConfig()
    calibration: CalibrationRef = CalibrationRef()
    drive: NominalDrive = Field(PAPER_ROAD, description="the lab's nominal model of this rig; "
                                "keys not given are the paper's road emulator's (Table 1)")
    control_api: ControlApiConfig = ControlApiConfig()
    estop: EstopConfig = EstopConfig()
    live_view: LiveViewConfig = LiveViewConfig()
    monitor: MonitorConfig = MonitorConfig()

    @field_validator("drive", mode="before")
    @classmethod
    def _drive_from_paper(cls, v: Any) -> Any:
        # A partial drive section keeps the rest of the paper's road emulator.
        if isinstance(v, dict):
            return {**PAPER_ROAD.model_dump(exclude_none=True), **v}
        return v
