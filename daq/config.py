"""Typed configuration of the acquisition daemon (``rig.yaml``).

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
    enabled: bool = True


class RecordingConfig(StrictModel):
    directory: str = "recordings"
    enabled: bool = True
    chunk_size: int = Field(256 * 1024, ge=4096, le=64 * 1024 * 1024)
    flush_interval_s: float = Field(1.0, gt=0.05, le=10.0,
                                    description="a crash loses at most about this much")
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


class Scenario(StrictModel):
    """The road situation the rig emulates (``ergorig plan road`` takes the same)."""

    gear: str = Field("52/17", pattern=r"^\d{1,3}/\d{1,3}$|^\d+(\.\d+)?$")
    model: Literal["eq5", "eq4", "martin"] = "eq5"
    rider_mass_kg: float = Field(77.8, gt=20, le=200)
    bike_mass_kg: float = Field(12.3, gt=3, le=50)
    grade: float = Field(0.0, ge=-0.3, le=0.3)
    wind_mps: float = Field(0.0, ge=-30, le=30)


class GearStage(StrictModel):
    name: str
    ratio: float = Field(gt=0, le=100, description="flywheel turns per crank turn")


class ChainOption(StrictModel):
    name: str
    K_Eff_Nm_per_rad: float = Field(gt=0, le=1e6, description="drivetrain stiffness with it, "
                                    "at the crank (measure with `ergorig calibrate stiffness`)")


def _paper_stages() -> list[GearStage]:
    return [GearStage(name="single stage 3.7:1 (Monark-like)", ratio=3.7),
            GearStage(name="three-stage 16.4:1 (the paper's emulator)", ratio=16.4)]


def _paper_chains() -> list[ChainOption]:
    return [ChainOption(name="standard 1/2-inch chain", K_Eff_Nm_per_rad=paper.K_EFF_CHAIN)]


class ErgometerConfig(StrictModel):
    """What this rig physically offers (``ergorig plan ergometer`` chooses from it)."""

    flywheel_inertia_kgm2: float = Field(0.3778, gt=0, le=50, description="the flywheel's own "
                                         "inertia; I_Eff = crank side + this × ratio²")
    crank_side_inertia_kgm2: float = Field(0.0, ge=0, le=10)
    stages: list[GearStage] = Field(default_factory=_paper_stages, min_length=1)
    chains: list[ChainOption] = Field(default_factory=_paper_chains, min_length=1)


class ControlConfig(StrictModel):
    """Closed-loop road-load control of the band brake (off by default)."""

    enabled: bool = False
    scenario: Scenario = Scenario()
    T_Eff_setpoint_Nm: float | None = Field(None, ge=0, le=100, description="a fixed target "
                                            "instead of the scenario's road load")
    kp_pct_per_Nm: float = Field(0.8, ge=0, le=50)
    ki_pct_per_Nm_s: float = Field(2.0, ge=0, le=100)
    rate_limit_pct_per_s: float = Field(40.0, gt=0, le=1000)
    position_min_pct: float = Field(0.0, ge=0, le=100)
    position_max_pct: float = Field(100.0, ge=0, le=100)
    frame_timeout_s: float = Field(0.07, gt=0.005, le=5.0, description="release the brake "
                                   "when encoder or pedal frames stop this long (checked every "
                                   "10 ms, so the release comes within 100 ms)")


class EmulationConfig(StrictModel):
    """Inertia emulation with a servo motor on the flywheel (model following)."""

    enabled: bool = False
    I_Eff_target: float = Field(paper.I_EFF_ROAD, gt=0, le=500,
                                description="the inertia to feel, kg m^2")
    T_Eff_target: float = Field(paper.T_EFF_60RPM, ge=0, le=200, description="the virtual plant's "
                                "resistance, N m (the physical brake should be set to it)")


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


class LiveViewConfig(StrictModel):
    """A Foxglove WebSocket server for the operator (docs/lab-guide.md)."""

    enabled: bool = False
    host: str = Field("127.0.0.1", description="bind address; loopback unless a lab network "
                      "needs it")
    port: int = Field(8765, ge=0, le=65535, description="0 picks a free port")
    rate_hz: float = Field(50.0, gt=0, le=1000, description="decimated rate of the 1 kHz signals")


class RigConfig(StrictModel):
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
    control: ControlConfig = ControlConfig()
    ergometer: ErgometerConfig = ErgometerConfig()
    control_api: ControlApiConfig = ControlApiConfig()
    emulation: EmulationConfig = EmulationConfig()
    live_view: LiveViewConfig = LiveViewConfig()

    @field_validator("drive", mode="before")
    @classmethod
    def _drive_from_paper(cls, v: Any) -> Any:
        # A partial drive section keeps the rest of the paper's road emulator.
        if isinstance(v, dict):
            return {**PAPER_ROAD.model_dump(exclude_none=True), **v}
        return v
