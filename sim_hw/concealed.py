"""Recordings with concealed effects, for proving discrepancy discovery.

:func:`scenario` draws, from a seed, a simulator configuration that hides
zero, one or two effects from the nominal model the lab would give
(the sidecar), with a randomised rider, noise, cadence protocol and inertia.
``outside:NAME`` conceals an effect that is not in the discovery library
(:data:`OUTSIDE`); ``outside`` alone is the first of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from contract import paper
from contract.errors import ConfigError
from pipeline.models import damping_ratio

LIBRARY = ("drivetrain_compliance", "freewheel_decoupling", "speed_dependent_resistance",
           "inertia_error", "sensor_delay", "torque_sensor_gain", "sensor_lowpass",
           "periodic_load", "drivetrain_backlash")
#: Effects outside the discovery library, each a real fault of a rig:
#: - ``encoder_eccentricity``: the encoder mounted off-centre, a 1/rev error in the angle;
#: - ``crank_locked_load``: a load locked to the crank's angle (a crank arm or chainring
#:   that rubs once or twice a turn), which no library load (they turn with the wheel) is;
#: - ``clock_drift``: the dynamometers' clock runs fast against the encoder's, so their
#:   lag grows through the recording (a delay that is not a constant);
#: - ``force_crosstalk``: each dynamometer's tangential channel reads a share of its
#:   normal force (a torque error shaped like the push, not proportional to the torque).
OUTSIDE = ("encoder_eccentricity", "crank_locked_load", "clock_drift", "force_crosstalk")
#: Pairs the simulator cannot build (free play needs a chain that stays engaged).
IMPOSSIBLE = ({"freewheel_decoupling", "drivetrain_backlash"},)


@dataclass
class Scenario:
    name: str
    effects: tuple[str, ...]
    truth: dict[str, float]
    sim: dict[str, Any]          # SimConfig overrides
    nominal: dict[str, Any]      # the sidecar's model
    seconds: float


def _protocol(rng: np.random.Generator, seconds: float) -> list[dict[str, float]]:
    """Cadence plateaus (3–4) across 50–95 rpm, or a slow sweep."""
    if rng.random() < 0.25:
        lo, hi = sorted(rng.uniform(50, 95, 2))
        return [{"rpm": lo, "to_rpm": hi, "duration_s": seconds}]
    n = int(rng.integers(3, 5))
    rpms = np.sort(rng.choice(np.arange(50, 96, 5), n, replace=False))
    if rng.random() < 0.5:
        rpms = rpms[::-1]
    return [{"rpm": float(r), "duration_s": seconds / n} for r in rpms]


def _choppy(rider: dict[str, Any], rng: np.random.Generator) -> None:
    """Choppy pedalling, whose crank torque turns negative near the dead centres, by a
    rider who pushes through a crank that slows there (without the reflex the crank
    of a freewheel can settle where the torque crosses zero and rock there)."""
    rider["mean_torque_shape"][1] = float(rng.uniform(1.1, 1.25))
    rider["speed_reflex_time_s"] = 0.3


def scenario(effects: tuple[str, ...] | str, seed: int, seconds: float = 75.0,
             preset: str | None = None) -> Scenario:
    """A seeded random scenario hiding ``effects`` (``()`` for a null recording,
    ``"outside:NAME"`` for an out-of-library effect, :data:`OUTSIDE`)."""
    eff: tuple[str, ...] = (effects,) if isinstance(effects, str) else tuple(effects)
    for pair in IMPOSSIBLE:
        if pair <= set(eff):
            raise ConfigError(f"{' and '.join(sorted(pair))} cannot be concealed together: "
                              "free play needs a chain that stays engaged, and a freewheel "
                              "lets it go")
    rng = np.random.default_rng(seed)
    if preset is None:
        preset = "road" if ("drivetrain_compliance" in eff and rng.random() < 0.7) \
            else ("monark" if rng.random() < 0.6 else "road")
    I_nom = paper.I_EFF_ROAD if preset == "road" else paper.I_EFF_MONARK
    I_crk = float(rng.uniform(0.04, 0.09))
    T = float(rng.uniform(15, 28))
    drive: dict[str, Any] = {"I_Eff": I_nom, "I_Crk": I_crk, "K_Eff": None}
    sensors: dict[str, Any] = {"force_noise_N": float(rng.uniform(0.3, 1.5))}
    rider: dict[str, Any] = {
        "mean_torque_shape": [float(rng.uniform(0.7, 1.2)), float(rng.uniform(0.55, 0.75)),
                              float(rng.uniform(0.0, 0.15))],
        "peak_angle_deg": float(rng.uniform(85, 115)),
        "asymmetry": float(rng.uniform(-0.08, 0.08)),
        "ankle_amplitude_deg": float(rng.uniform(5, 20)),
        "plan": _protocol(rng, seconds),
    }
    truth: dict[str, float] = {}
    load: dict[str, float] = {}
    nominal = {"kind": "rigid", "I_Eff": I_nom, "T_Eff": T, "I_Crk": I_crk}
    for e in eff:
        if e == "drivetrain_compliance":
            truth["K_Eff"] = float(rng.uniform(1500, 6000))
            drive["K_Eff"] = truth["K_Eff"]
            drive["C_Eff"] = float(rng.uniform(0.5, 4.0))
        elif e == "sensor_delay":
            truth["delay_s"] = float(rng.uniform(0.003, 0.015))
            sensors["torque_delay_s"] = truth["delay_s"]
        elif e == "inertia_error":
            ratio = float(rng.choice([-1, 1]) * rng.uniform(0.04, 0.10))
            truth["I_Eff"] = I_nom * (1 + ratio)
            drive["I_Eff"] = truth["I_Eff"]
        elif e == "sensor_lowpass":
            truth["cutoff_hz"] = float(rng.uniform(8.0, 30.0))
            sensors["torque_lowpass_hz"] = truth["cutoff_hz"]
        elif e == "torque_sensor_gain":
            truth["gain"] = float(1 + rng.choice([-1, 1]) * rng.uniform(0.04, 0.10))
            sensors["torque_gain"] = truth["gain"]
        elif e == "speed_dependent_resistance":
            truth["c2"] = float(rng.uniform(0.01, 0.05)) if preset == "monark" \
                else float(rng.uniform(0.05, 0.25))
            drive["wind_c2"] = truth["c2"]
        elif e == "freewheel_decoupling":
            truth["I_Crk"] = float(rng.uniform(0.2, 0.5))
            drive["freewheel"] = True
            drive["I_Crk"] = truth["I_Crk"]
            nominal["I_Crk"] = truth["I_Crk"]
            _choppy(rider, rng)
        elif e == "drivetrain_backlash":
            truth["backlash_deg"] = float(rng.uniform(0.5, 3.0))
            drive["backlash_deg"] = truth["backlash_deg"]
            if "drivetrain_compliance" not in eff:
                # The lab knows its chain's stiffness; the play is what it does not know.
                drive["K_Eff"] = float(rng.uniform(1500, 6000))
                drive["C_Eff"] = float(rng.uniform(0.5, 4.0))
                nominal.update(kind="compliant", K_Eff=drive["K_Eff"], C_Eff=drive["C_Eff"])
            _choppy(rider, rng)     # play shows only where the torque reverses
        elif e == "periodic_load":
            # A load turning with the wheel: an order between crank harmonics.
            k = float(rng.integers(1, 5))
            truth["order"] = k + float(rng.uniform(0.15, 0.85))
            truth["amplitude_Nm"] = float(rng.uniform(2.0, 6.0)) if preset == "road" \
                else float(rng.uniform(0.5, 2.0))
            load = {"periodic_Nm": truth["amplitude_Nm"], "periodic_order": truth["order"],
                    "periodic_phase_deg": float(rng.uniform(-180, 180))}
        elif e in ("outside", "outside:encoder_eccentricity"):
            sensors["encoder_eccentricity_deg"] = float(rng.uniform(0.15, 0.4))
            sensors["encoder_eccentricity_phase_deg"] = float(rng.uniform(0, 360))
        elif e == "outside:crank_locked_load":
            load = {"periodic_Nm": float(rng.uniform(2.0, 6.0)) if preset == "road"
                    else float(rng.uniform(0.5, 2.0)),
                    "periodic_order": float(rng.integers(1, 3)),
                    "periodic_phase_deg": float(rng.uniform(-180, 180))}
        elif e == "outside:clock_drift":
            sensors["clock_drift_ppm"] = float(rng.uniform(60, 150))
        elif e == "outside:force_crosstalk":
            sensors["force_crosstalk"] = float(rng.choice([-1, 1]) * rng.uniform(0.03, 0.08))
        else:
            raise ConfigError(f"unknown effect {e!r}: expected one of {', '.join(LIBRARY)}, "
                              "a combination joined by '+', 'none', 'outside' or 'outside:' "
                              f"and one of {', '.join(OUTSIDE)}")
    if "drivetrain_compliance" in eff:
        # What a found compliance's damping is judged against (the true drive's).
        truth["damping_ratio"] = damping_ratio(drive["C_Eff"], drive["K_Eff"], drive["I_Crk"],
                                               drive["I_Eff"])
    # The brake is set so that the resistance at the protocol's mean cadence is T.
    c2 = drive.get("wind_c2", 0.0)
    w_mid = np.mean([p["rpm"] for p in rider["plan"]]) * 2 * np.pi / 60
    brake = {"T_Eff": max(T - c2 * w_mid ** 2, 2.0)}
    if c2:
        nominal["T_Eff"] = T
    sim = {"preset": "custom", "seed": seed, "drive": drive, "brake": brake, "sensors": sensors,
           "rider": rider}
    if load:
        sim["load"] = load
    name = "+".join(eff).replace(":", "-") if eff else "null"
    return Scenario(name=name, effects=tuple(e for e in eff if not e.startswith("outside")),
                    truth=truth,
                    sim=sim, nominal=nominal, seconds=seconds)
