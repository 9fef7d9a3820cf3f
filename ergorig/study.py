"""Protocol-driven study sessions (``ergorig session run``).

A protocol file lists the conditions (inertia configuration, the load, the
target cadence, duration and warm-up), the subjects, and the order
(optionally randomised per subject with a recorded seed).  A session walks
the operator through one subject's trials: what to change on the rig by
hand, what is applied automatically, a trial recorded to its own MCAP with
a predictable name and full metadata, a quality check on the spot with a
redo, and a state file so that an interrupted session resumes where it
stopped without touching what is already recorded.

On the lab rig each trial runs the daemon here, on the configured bus, for
the trial's duration (stop the daemon service first).  On the virtual rig
(``--virtual``) the simulator stands in for the rig and the rider.  This
composition module may import :mod:`sim_hw` for that.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import random
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from contract import paper
from contract import streams as S
from contract.config import StrictModel, read_yaml, validate
from contract.errors import ConfigError, InputDataError, LinkError


class Condition(StrictModel):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")
    title: str = ""
    setup: str = Field("", description="what the operator changes by hand (flywheel, chain)")
    inertia_kgm2: float = Field(gt=0, le=500, description="the configuration's I_Eff")
    K_Eff: float | None = Field(paper.K_EFF_CHAIN, gt=0,
                                description="drivetrain stiffness (virtual rig)")
    T_Eff_Nm: float | None = Field(None, ge=0, le=100, description="brake setting (applied "
                                   "by road-load control on a real rig)")
    cadence_rpm: float = Field(gt=20, le=150)
    duration_s: float = Field(30.0, gt=1, le=3600)
    warmup_s: float = Field(8.0, ge=0, le=600)


class Subjects(StrictModel):
    ids: list[str] | None = None
    scheme: str | None = Field(None, description="e.g. 'S{n:02d}'")
    count: int | None = Field(None, ge=1, le=1000)

    @model_validator(mode="after")
    def _one(self) -> Subjects:
        if (self.ids is None) == (self.scheme is None):
            raise ValueError("give either ids or scheme (with count)")
        if self.scheme is not None and self.count is None:
            raise ValueError("scheme needs count")
        return self

    def all(self) -> list[str]:
        if self.ids is not None:
            return list(self.ids)
        assert self.scheme is not None and self.count is not None
        return [self.scheme.format(n=i + 1) for i in range(self.count)]


class Order(StrictModel):
    mode: Literal["fixed", "randomised"] = "fixed"
    seed: int = 0


class Quality(StrictModel):
    max_lost_samples: int = Field(0, ge=0)
    cadence_tolerance_rpm: float = Field(3.0, gt=0, le=30)
    min_mean_torque_Nm: float = Field(0.5, ge=-10, le=100, description="below this the rider "
                                      "was freewheeling, not riding")


class Protocol(StrictModel):
    study: str = Field(pattern=r"^[A-Za-z0-9_-]{1,40}$")
    description: str = ""
    subjects: Subjects
    order: Order = Order()
    quality: Quality = Quality()
    conditions: list[Condition] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique(self) -> Protocol:
        names = [c.name for c in self.conditions]
        if len(set(names)) != len(names):
            raise ValueError(f"conditions: names must be unique, got {names}")
        return self


def load_protocol(path: str | Path) -> tuple[Protocol, str]:
    """The validated protocol and the SHA-256 of its exact bytes."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the protocol: {e.strerror}") from None
    return validate(Protocol, read_yaml(p), str(p)), "sha256:" + hashlib.sha256(raw).hexdigest()


def order_for(proto: Protocol, subject: str) -> list[Condition]:
    cs = list(proto.conditions)
    if proto.order.mode == "randomised":
        rnd = random.Random(f"{proto.order.seed}:{subject}")
        rnd.shuffle(cs)
    return cs


def trial_stem(study: str, subject: str, condition: str, trial: int) -> str:
    return f"{study}_{subject}_{condition}_t{trial:02d}"


def quality(proto: Protocol, c: Condition, summary: dict[str, Any]) -> list[str]:
    """Why a trial fails its quality check (empty: it passes)."""
    q = proto.quality
    why = []
    lost = int(summary["drops"])
    if lost > q.max_lost_samples:
        why.append(f"{lost} samples lost (allowed {q.max_lost_samples})")
    cad = summary.get("mean_cadence_rpm")
    if cad is None or abs(cad - c.cadence_rpm) > q.cadence_tolerance_rpm:
        why.append(f"cadence {cad if cad is None else round(cad, 1)} rpm, target "
                   f"{c.cadence_rpm:g} ± {q.cadence_tolerance_rpm:g}")
    tq = summary.get("mean_torque_Nm")
    if tq is None or tq < q.min_mean_torque_Nm:
        why.append(f"mean torque {tq} N·m below {q.min_mean_torque_Nm:g}: freewheeling")
    return why


class SessionState:
    """``session.json`` beside a subject's trials: what is done, written atomically."""

    def __init__(self, path: Path, proto_hash: str, subject: str, order: list[str]):
        self.path = path
        self.data: dict[str, Any] = {"protocol_hash": proto_hash, "subject": subject,
                                     "order": order, "trials": []}
        if path.exists():
            try:
                old = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as e:
                raise InputDataError(f"{path}: corrupt session state ({e}); the recordings "
                                     "beside it are untouched — move it aside to restart") from None
            if old.get("protocol_hash") != proto_hash:
                raise InputDataError(f"{path}: recorded with another protocol "
                                     f"({old.get('protocol_hash')}); use that protocol, or a "
                                     "new output directory")
            self.data = old

    def done(self) -> set[str]:
        return {t["condition"] for t in self.data["trials"] if t["accepted"]}

    def next_trial(self, condition: str) -> int:
        return 1 + sum(1 for t in self.data["trials"] if t["condition"] == condition)

    def add(self, entry: dict[str, Any]) -> None:
        self.data["trials"].append(entry)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=".session.")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(self.data, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)


class SessionControl:
    """Session requests over Zenoh, under the control ACL: queries on
    ``ergorig/<rig>/control/session/{start,stop,mark,status}`` on an authenticated
    session of its own (``control_api`` users and operators; its own port)."""

    def __init__(self, api: Any, rig_id: str, listen: str):
        import zenoh

        from daq.control_api import server_config

        self.rig_id = rig_id
        self.go = threading.Event()          # start: proceed past the operator's prompt
        self.daemon: Any = None
        self.stop_trial: Any = None
        self.state: dict[str, Any] = {"phase": "idle"}
        self._s = zenoh.open(server_config(api.model_copy(update={"listen": [listen]}), rig_id))
        self._q = self._s.declare_queryable(S.key(rig_id, f"{S.CONTROL}/session/*"),
                                            self._on)

    def _on(self, q: Any) -> None:
        cmd = str(q.key_expr).rsplit("/", 1)[-1]
        body = json.loads(q.payload.to_bytes()) if q.payload else {}
        ok, why = True, ""
        if cmd == "start":
            self.go.set()
        elif cmd == "stop":
            if self.stop_trial is None:
                ok, why = False, "no trial is recording"
            else:
                self.state["stopped_by_request"] = True
                self.stop_trial.set()
        elif cmd == "mark":
            if self.daemon is None:
                ok, why = False, "no trial is recording"
            else:
                self.daemon.event("mark", label=str(body.get("label", ""))[:200],
                                  source="session control")
        elif cmd != "status":
            ok, why = False, f"unknown session command {cmd!r}: start, stop, mark, status"
        q.reply(q.key_expr, json.dumps({"accepted": ok, "reason": why, "session": self.state}))

    def attach(self, daemon: Any, stop: Any) -> None:
        self.daemon, self.stop_trial = daemon, stop

    def detach(self) -> None:
        self.daemon, self.stop_trial = None, None

    def close(self) -> None:
        self._q.undeclare()
        self._s.close()


def run_session(proto_path: str, subject: str, out: Path, *, virtual: bool, operator: str,
                notes: str, ask: Callable[[str], str] | None, log: Callable[[str], None],
                seed: int = 1, config: str | None = None, max_redos: int = 2,
                realtime: bool = False, display: Any = None,
                control: SessionControl | None = None) -> dict[str, Any]:
    """One subject's session.  ``ask`` None: scripted (no prompts).  ``display``: a
    :class:`ergorig.rider_display.RiderDisplay` to drive (trials then run in real time)."""
    proto, phash = load_protocol(proto_path)
    if subject not in proto.subjects.all():
        raise ConfigError(f"{proto_path} [subjects]: {subject!r} is not in this study "
                          f"({', '.join(proto.subjects.all()[:5])}…)")
    order = order_for(proto, subject)
    sdir = out / proto.study / subject
    state = SessionState(sdir / "session.json", phash, subject, [c.name for c in order])
    done = state.done()
    results = []
    for i, c in enumerate(order):
        if c.name in done:
            log(f"[{i + 1}/{len(order)}] {c.name}: already recorded, skipped")
            continue
        redo = 0
        while True:
            trial = state.next_trial(c.name)
            log(f"[{i + 1}/{len(order)}] {c.name} (trial {trial}): {c.title or c.name}")
            if c.setup:
                log(f"  set up by hand: {c.setup}")
            log(f"  applied: load {c.T_Eff_Nm} N·m; rider asked for {c.cadence_rpm:g} rpm")
            if control is not None:
                control.state = {"phase": "waiting", "condition": c.name, "trial": trial}
                control.go.clear()
            if ask is not None and control is not None:
                log("  Press Enter (or send control/session/start) when the rider is "
                    "pedalling steadily")
                threading.Thread(target=_enter_then, args=(ask, control.go), name="enter-key",
                                 daemon=True).start()
                control.go.wait()
            elif ask is not None:
                ask("  Press Enter when the rider is pedalling steadily ")
            if control is not None:
                control.state = {"phase": "recording", "condition": c.name, "trial": trial}
            if display is not None:
                display.trial(f"{c.title or c.name} — trial {trial}", c.cadence_rpm,
                              c.duration_s)
            if virtual:
                s = _virtual_trial(proto, c, subject, trial, sdir, phash, operator, notes,
                                   seed + i + 100 * redo, config,
                                   realtime or display is not None or control is not None,
                                   display, control)
            else:
                s = _rig_trial(proto, c, subject, trial, sdir, phash, operator, notes, config,
                               control)
            why = quality(proto, c, s)
            if control is not None:
                if control.state.pop("stopped_by_request", False):
                    why.append("stopped early by a session/stop request")
                control.detach()
                control.state = {"phase": "idle", "last": c.name}
            entry = {"condition": c.name, "trial": trial, "file": s["mcap"],
                     "accepted": not why, "quality": why,
                     "mean_cadence_rpm": s["mean_cadence_rpm"], "lost_samples": s["drops"],
                     "time": dt.datetime.now(dt.UTC).isoformat()}
            if display is not None:
                display.finished("redo" if why else f"{c.name}: done, well ridden")
            if why:
                log(f"  quality check failed: {'; '.join(why)}")
                again = redo < max_redos if ask is None else \
                    (ask("  Redo this trial? [Y/n] ").strip().lower() or "y")[0] == "y"
                state.add(entry)
                if again:
                    redo += 1
                    continue
            else:
                log(f"  ok: {s['mean_cadence_rpm']:.1f} rpm, {s['drops']} lost → {s['mcap']}")
                state.add(entry)
            results.append(entry)
            break
    return {"study": proto.study, "subject": subject, "protocol_hash": phash,
            "order": [c.name for c in order], "trials": state.data["trials"],
            "directory": str(sdir)}


def _new_stem(proto: Protocol, subject: str, c: Condition, trial: int, sdir: Path) -> str:
    """The trial's file stem; a file already there that session.json does not know is
    never touched."""
    stem = trial_stem(proto.study, subject, c.name, trial)
    if (sdir / f"{stem}.mcap").exists():
        raise InputDataError(f"{sdir / stem}.mcap exists and is not in session.json: "
                             "refusing to touch it")
    return stem


def _trial_metadata(proto: Protocol, c: Condition, subject: str, trial: int, phash: str,
                    operator: str, notes: str) -> dict[str, str]:
    return {"study": proto.study, "trial": str(trial), "protocol_hash": phash,
            "operator": operator, "operator_notes": notes,
            "target_cadence_rpm": str(c.cadence_rpm), "condition_title": c.title,
            "inertia_kgm2": str(c.inertia_kgm2)}


def _rig_trial(proto: Protocol, c: Condition, subject: str, trial: int, sdir: Path, phash: str,
               operator: str, notes: str, config: str | None, control: Any = None
               ) -> dict[str, Any]:
    """A trial on the lab rig: the daemon runs here for the trial's duration on the
    configured bus, with the rig's calibration; the condition's load is applied by
    road-load control when the rig config enables it."""
    import threading as _th

    from ergorig.session import daemon_session, estop_controls, load_rig_config, open_bus, resolve_calibration

    stem = _new_stem(proto, subject, c, trial, sdir)
    ov: dict[str, Any] = {"recording": {"directory": str(sdir), "subject": subject,
                                        "condition": c.name, "filename": stem,
                                        "extra": _trial_metadata(proto, c, subject, trial,
                                                                 phash, operator, notes)},
                          "drive": {"I_Eff": c.inertia_kgm2}}
    cfg = load_rig_config(config, ov)
    if cfg.control.enabled and c.T_Eff_Nm is not None:
        cfg = load_rig_config(config, {**ov, "control": {"T_Eff_setpoint_Nm": c.T_Eff_Nm}})
    cal = resolve_calibration(cfg, None, uncalibrated=False)
    bus = open_bus(cfg)
    stop = _th.Event()
    try:
        with daemon_session(cfg, bus, cal) as s, estop_controls(s.daemon):
            if control is not None:
                control.attach(s.daemon, stop)
            s.daemon.run(stop=stop, duration_s=c.duration_s)
            summ = s.daemon.summary()
    finally:
        bus.shutdown()
    return summ


def _enter_then(ask: Callable[[str], str], go: threading.Event) -> None:
    """The operator's Enter, or a session/start request: whichever comes first."""
    try:
        ask("")
    except EOFError:
        return
    go.set()


def _virtual_trial(proto: Protocol, c: Condition, subject: str, trial: int, sdir: Path,
                   phash: str, operator: str, notes: str, seed: int, config: str | None,
                   realtime: bool = False, display: Any = None,
                control: SessionControl | None = None) -> dict[str, Any]:
    from ergorig.virtual_rig import run_virtual_rig

    stem = _new_stem(proto, subject, c, trial, sdir)
    # Each simulated subject is its own rider (seeded by the subject id).
    rider_seed = int(hashlib.sha256(subject.encode()).hexdigest()[:6], 16)
    sim = {"preset": "custom", "seed": rider_seed + seed,
           "drive": {"I_Eff": c.inertia_kgm2, "K_Eff": c.K_Eff},
           "rider": {"plan": [{"rpm": c.cadence_rpm, "duration_s": 36000}],
                     "warmup_s": c.warmup_s},
           **({"brake": {"T_Eff": c.T_Eff_Nm}} if c.T_Eff_Nm is not None else {})}
    extra = _trial_metadata(proto, c, subject, trial, phash, operator, notes)
    ov = {"zenoh": {"enabled": False},
          "recording": {"subject": subject, "condition": c.name, "filename": stem,
                        "extra": extra},
          "drive": {"kind": "rigid", "I_Eff": c.inertia_kgm2,
                    "T_Eff": c.T_Eff_Nm if c.T_Eff_Nm is not None else paper.T_EFF_60RPM}}
    hook = control.attach if control is not None else None
    if display is None:
        return run_virtual_rig(c.duration_s, sdir, config=config, realtime=realtime,
                               overrides=ov, sim_overrides=sim, started=hook)
    # With the rider's display: the daemon publishes on a free loopback port and the
    # display follows it over Zenoh, as it would follow a lab daemon.
    import time as _time

    from daq.config import ZenohConfig
    from daq.publisher import open_session
    from ergorig.session import free_loopback_port

    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    ov["zenoh"] = {"enabled": True, "listen": [ep]}
    box: dict[str, Any] = {}

    def go() -> None:
        try:
            box["s"] = run_virtual_rig(c.duration_s, sdir, config=config, realtime=realtime,
                                       overrides=ov, sim_overrides=sim, started=hook)
        except BaseException as e:  # re-raised below
            box["e"] = e

    th = threading.Thread(target=go, name="trial")
    th.start()
    zs = None
    for _ in range(100):
        try:
            zs = open_session(ZenohConfig(mode="client", listen=[], connect=[ep]))
            break
        except LinkError:          # the trial's daemon is not listening yet
            if not th.is_alive():
                break
            _time.sleep(0.05)
    try:
        if zs is not None:
            display.follow(zs, "virtual")
        display.recording()
        th.join()
    finally:
        display.unfollow()
        if zs is not None:
            zs.close()
    if "e" in box:
        raise box["e"]
    return box["s"]


# --------------------------------------------------------------------------- study analysis
def analyze_study(study_dir: Path, *, workers: int | None = None, scheduler: str | None = None,
                  progress: Callable[[int, int, str], None] | None = None) -> dict[str, Any]:
    """Every trial under ``study_dir``, in parallel (Dask: local processes by
    default, or a Dask distributed scheduler's address), then the study."""
    import dask
    from dask.callbacks import Callback

    from pipeline.study import aggregate, trial

    paths = sorted(str(p) for p in Path(study_dir).rglob("*.mcap") if not p.name.startswith("."))
    if not paths:
        raise InputDataError(f"{study_dir}: no .mcap recordings found")
    tasks = [dask.delayed(trial)(p, dask_key_name=f"trial-{i}") for i, p in enumerate(paths)]
    done = [0]

    class _Progress(Callback):
        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, worker_id: Any) -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], len(paths), str(result.get("file", key)))

    if scheduler:
        from distributed import Client

        with Client(scheduler) as client:
            futs = client.compute(tasks)
            results = []
            for i, f in enumerate(futs):
                results.append(f.result())
                if progress is not None:
                    progress(i + 1, len(paths), results[-1]["file"])
    else:
        with _Progress():
            results = list(dask.compute(*tasks, scheduler="processes",
                                        num_workers=workers or os.cpu_count() or 2))
    # Conditions at the same cadence: the heaviest configuration against the lightest.
    by_cad: dict[float, dict[str, float]] = {}
    for r in results:
        if r.get("ok"):
            by_cad.setdefault(round(r["cadence_rpm"] / 5) * 5, {})[r["condition"]] = \
                r["inertia_kgm2"]
    pairs = []
    for cad in sorted(by_cad):
        cs = by_cad[cad]
        if len(cs) >= 2:
            pairs.append((max(cs, key=cs.__getitem__), min(cs, key=cs.__getitem__)))
    out = aggregate(results, pairs)
    # Trials that failed the quality check on the spot (session.json), with the reason.
    qf = []
    for sj in Path(study_dir).rglob("session.json"):
        for t in json.loads(sj.read_text(encoding="utf-8")).get("trials", []):
            if not t.get("accepted"):
                qf.append({"file": t["file"], "reason": "; ".join(t.get("quality", []))})
    out["failed"] = out["failed"] + qf
    out["per_trial"] = [{k: r.get(k) for k in ("file", "subject", "condition", "trial", "ok",
                                                "cadence_rpm", "rigid_rms_deg",
                                                "compliant_rms_deg", "K_Eff", "reason")}
                        for r in results]
    out["findings"] = findings(out)
    return out


def findings(out: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's qualitative findings, checked on this study."""
    res = []
    conds = out["conditions"]
    for comp in out["comparisons"]:
        res.append({"finding": f"{comp['a']} and {comp['b']} differ in crank-angle residual "
                               "(the paper: 0.63° at 60 rpm, 0.80° at 75 rpm)",
                    "passed": comp["rms_difference_deg"] > 0.3,
                    "detail": f"{comp['rms_difference_deg']:.2f}° rms (mean over subjects "
                              f"{comp['per_subject_mean_deg']:.2f}°)"})
        a = conds[comp["a"]]
        res.append({"finding": f"{comp['a']} (high inertia) needs the compliant model: it "
                               "fits better than the noncompliant one",
                    "passed": a["compliant_rms_deg"][0] < a["rigid_rms_deg"][0],
                    "detail": f"compliant {a['compliant_rms_deg'][0]:.3f}° vs noncompliant "
                              f"{a['rigid_rms_deg'][0]:.3f}°"})
    return res


def write_report(out: dict[str, Any], report: Path) -> dict[str, str]:
    """HTML with embedded figures, and the tables as CSV."""
    import base64
    import csv
    import html
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    report.mkdir(parents=True, exist_ok=True)
    conds = out["conditions"]
    x = np.linspace(0, 360, 360, endpoint=False)
    figs = {}
    for c, v in conds.items():
        # As the paper's Figs. 3/4: crank torque on top, the residual below, with both
        # models' residuals (means across subjects); legends beside the axes.
        fig, (bx, ax) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
        bx.plot(x, v["torque_mean_Nm"], color="black", lw=2, label="mean across subjects")
        bx.set(ylabel="crank torque (N·m)", title=f"{c}: {v['cadence_rpm']:.1f} rpm, "
               f"{v['n']} subjects")
        bx.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7)
        m, sd = np.array(v["residual_mean_deg"]), np.array(v["residual_sd_deg"])
        ax.fill_between(x, m - sd, m + sd, color="0.85", label="± sd across subjects")
        for s, r in zip(v["subjects"], v["residual_by_subject_deg"], strict=True):
            ax.plot(x, r, lw=0.6, alpha=0.6, label=s)
        ax.plot(x, m, color="black", lw=2, label="experiment (mean)")
        if "rigid_residual_mean_deg" in v:
            ax.plot(x, v["rigid_residual_mean_deg"], color="tab:red", ls=":", lw=2,
                    label="noncompliant model")
            ax.plot(x, v["compliant_residual_mean_deg"], color="tab:blue", ls="--", lw=2,
                    label="compliant model")
        ax.set(xlabel="crank angle from TDC (deg)", ylabel="crank-angle residual (deg)",
               xticks=range(0, 361, 90))
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
        fig.savefig(report / f"{c}.png", dpi=90, bbox_inches="tight")
        plt.close(fig)
        figs[c] = base64.b64encode(buf.getvalue()).decode()
    files = {}
    with open(report / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(out["per_trial"][0]))
        w.writeheader()
        w.writerows(out["per_trial"])
    files["trials_csv"] = str(report / "trials.csv")
    with open(report / "conditions.csv", "w", newline="") as f:
        w2 = csv.writer(f)
        w2.writerow(["condition", "subjects", "cadence_rpm", "residual_rms_deg",
                     "rigid_rms_deg_mean", "rigid_rms_deg_sd", "compliant_rms_deg_mean",
                     "compliant_rms_deg_sd", "K_Eff_mean", "K_Eff_sd"])
        for c, v in conds.items():
            w2.writerow([c, v["n"], f"{v['cadence_rpm']:.2f}", f"{v['residual_rms_deg']:.4f}",
                         *(f"{x:.4f}" for x in v["rigid_rms_deg"]),
                         *(f"{x:.4f}" for x in v["compliant_rms_deg"]),
                         *(f"{x:.0f}" for x in v["compliant_K_Eff"])])
    files["conditions_csv"] = str(report / "conditions.csv")
    with open(report / "comparisons.csv", "w", newline="") as f:
        w3 = csv.writer(f)
        w3.writerow(["a", "b", "rms_difference_deg", "per_subject_mean_deg"])
        for cp in out["comparisons"]:
            w3.writerow([cp["a"], cp["b"], f"{cp['rms_difference_deg']:.4f}",
                         f"{cp['per_subject_mean_deg']:.4f}"])
    files["comparisons_csv"] = str(report / "comparisons.csv")
    e = html.escape
    rows = "".join(f"<tr><td>{e(c)}</td><td>{v['n']}</td><td>{v['cadence_rpm']:.1f}</td>"
                   f"<td>{v['rigid_rms_deg'][0]:.3f} ± {v['rigid_rms_deg'][1]:.3f}</td>"
                   f"<td>{v['compliant_rms_deg'][0]:.3f} ± {v['compliant_rms_deg'][1]:.3f}</td>"
                   f"<td>{v['compliant_K_Eff'][0]:.0f}</td></tr>" for c, v in conds.items())
    comp = "".join(f"<tr><td>{e(c['a'])} vs {e(c['b'])}</td><td>{c['rms_difference_deg']:.3f}"
                   f"</td><td>{c['per_subject_mean_deg']:.3f}</td></tr>"
                   for c in out["comparisons"])
    finds = "".join(f"<li>{'✔' if f['passed'] else '✘'} {e(f['finding'])}: {e(f['detail'])}"
                    "</li>" for f in out["findings"])
    failed = "".join(f"<li>{e(f['file'])}: {e(f['reason'])}</li>" for f in out["failed"]) \
        or "<li>none</li>"
    imgs = "".join(f"<h3>{e(c)}</h3><img alt='{e(c)}' src='data:image/png;base64,{b}'>"
                   for c, b in figs.items())
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>ergorig study report
</title><style>body{{font-family:sans-serif;max-width:900px;margin:auto}}td,th{{padding:2px 8px;
border-bottom:1px solid #ddd}}</style></head><body>
<h1>Study report</h1><p>{out['analysed']} of {out['trials']} recordings analysed.</p>
<h2>Findings</h2><ul>{finds}</ul>
<h2>Conditions (mean ± sd across subjects)</h2><table><tr><th>condition</th><th>subjects</th>
<th>rpm</th><th>noncompliant rms (°)</th><th>compliant rms (°)</th><th>K_Eff</th></tr>{rows}</table>
<h2>Between conditions</h2><table><tr><th>pair</th><th>rms difference of the means (°)</th>
<th>mean per subject (°)</th></tr>{comp}</table>
<h2>Trials not used</h2><ul>{failed}</ul><h2>Figures (each subject's contribution shown)</h2>
{imgs}</body></html>"""
    (report / "index.html").write_text(doc, encoding="utf-8")
    files["html"] = str(report / "index.html")
    return files
