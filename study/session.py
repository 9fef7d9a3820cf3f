"""Protocol-driven study sessions (``ergorig session run``).

A protocol file lists the conditions (inertia configuration, the load, the
target cadence, duration and warm-up), the subjects, and the order
(optionally randomised per subject with a recorded seed).  A session walks
the operator through one subject's trials: what to change on the rig by
hand, what is applied automatically, a trial recorded to its own MCAP with
a predictable name and full metadata, a quality check on the spot with a
redo, and a state file so that an interrupted session resumes where it
stopped without touching what is already recorded.

A trial stopped by Ctrl-C is finalised, kept, and recorded in ``session.json`` as
interrupted; the session then stops (exit 130), and the same command resumes with the
next trial number.  A trial whose process was killed leaves a recording that
``session.json`` does not name: the next run adopts it (recovering it first when it was
never finalised, into a file beside it), records it as interrupted, says so, and goes on.

How a trial is recorded is the caller's (:class:`TrialRunner`): the CLI
composes the lab rig's runner (the daemon on the configured bus) or the
virtual rig's (``rig.trials``).  Thread ownership: the session runs on
the caller's thread; :class:`SessionControl` answers queries on Zenoh's.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any
from typing import Protocol as TypingProtocol

from contract import streams as S
from contract.errors import ConfigError, InputDataError
from study.protocol import Condition, Protocol, load_protocol, order_for, quality, trial_stem


class TrialRunner(TypingProtocol):
    """Records one trial and returns the daemon's summary."""

    def __call__(self, t: Trial) -> dict[str, Any]: ...


class TrialProgress:
    """A line on the operator's terminal while a trial records, every
    :attr:`EVERY_S` of wall time (so at least one every 2 s): data time, samples,
    cadence, mean torque, lost samples: what says the rig and the rider are going."""

    EVERY_S = 1.5

    def __init__(self, log: Callable[[str], None], duration_s: float):
        self.log, self.duration_s = log, duration_s
        self._done = threading.Event()
        self._th: threading.Thread | None = None

    def watch(self, daemon: Any) -> None:
        self._th = threading.Thread(target=self._run, args=(daemon,), name="trial-progress",
                                    daemon=True)
        self._th.start()

    def _run(self, daemon: Any) -> None:
        while not self._done.wait(self.EVERY_S):
            self.log(self.line(daemon))

    def line(self, daemon: Any) -> str:
        tl = daemon.tally
        t = tl.samples * daemon.dt
        cad = f"{tl.cadence_rpm:.1f} rpm" if tl.cadence_rpm is not None else "(no whole cycle yet)"
        tq = f"{tl.mean_torque:.1f} N·m" if tl.mean_torque is not None else "- N·m"
        return (f"  recording {t:5.1f}/{self.duration_s:g} s: cadence {cad}, mean torque {tq}, "
                f"{daemon.asm.counts.dropped_samples} lost")

    def close(self) -> None:
        self._done.set()
        if self._th is not None:
            self._th.join()


class Trial:
    """One trial to record: the condition, who, where, and its metadata.

    A runner calls :meth:`started` once its daemon runs: the session's control
    (``session/stop``) and the progress lines attach to it there."""

    def __init__(self, proto: Protocol, c: Condition, subject: str, trial: int, sdir: Path,
                 phash: str, operator: str, notes: str, seed: int, realtime: bool,
                 display: Any, control: SessionControl | None = None,
                 progress: TrialProgress | None = None):
        self.proto, self.c, self.subject, self.trial = proto, c, subject, trial
        self.sdir, self.phash, self.seed, self.realtime = sdir, phash, seed, realtime
        self.display, self.control, self.progress = display, control, progress
        self.stem = _new_stem(proto, subject, c, trial, sdir)
        self.metadata = _trial_metadata(proto, c, subject, trial, phash, operator, notes)

    def started(self, daemon: Any, stop: threading.Event) -> None:
        if self.control is not None:
            self.control.attach(daemon, stop)
        if self.progress is not None:
            self.progress.watch(daemon)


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

    def files(self) -> set[str]:
        """Every recording the state names (a trial's, and the original a recovered one
        was made from)."""
        return {Path(f).name for t in self.data["trials"]
                for f in (t.get("file"), t.get("original")) if f}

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


class TrialInterrupted(KeyboardInterrupt):
    """The operator stopped a trial (Ctrl-C): it is kept and recorded as interrupted,
    and the session stops here."""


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


def run_session(proto_path: str, subject: str, out: Path, *, runner: TrialRunner,
                operator: str, notes: str, ask: Callable[[str], str] | None,
                log: Callable[[str], None], seed: int = 1, max_redos: int = 2,
                realtime: bool = False, display: Any = None,
                control: SessionControl | None = None) -> dict[str, Any]:
    """One subject's session, each trial recorded by ``runner``.  ``ask`` None:
    scripted (no prompts).  ``display``: a rider's display to drive (trials then run
    in real time)."""
    proto, phash = load_protocol(proto_path)
    if subject not in proto.subjects.all():
        raise ConfigError(f"{proto_path} [subjects]: {subject!r} is not in this study "
                          f"({', '.join(proto.subjects.all()[:5])}…)")
    order = order_for(proto, subject)
    sdir = out / proto.study / subject
    state = SessionState(sdir / "session.json", phash, subject, [c.name for c in order])
    adopted = _adopt_leftovers(proto, subject, sdir, state, log)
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
            ticker = TrialProgress(log, c.duration_s)
            t = Trial(proto, c, subject, trial, sdir, phash, operator, notes,
                      seed + i + 100 * redo,
                      realtime or display is not None or control is not None, display,
                      control, ticker)
            try:
                s = runner(t)
            except KeyboardInterrupt:
                _interrupted(state, t, None, log)
                raise
            finally:
                ticker.close()
            if s.get("exit_code") == 130:         # Ctrl-C: the trial stopped, finalised
                _interrupted(state, t, s, log)
                raise TrialInterrupted(f"{c.name} trial {trial} interrupted")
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
            "directory": str(sdir), "adopted": adopted}


def _interrupted(state: SessionState, t: Trial, summary: dict[str, Any] | None,
                 log: Callable[[str], None]) -> None:
    """A trial the operator stopped: kept as it is, recorded as interrupted."""
    path = Path(summary["mcap"]) if summary and summary.get("mcap") else \
        t.sdir / f"{t.stem}.mcap"
    state.add({"condition": t.c.name, "trial": t.trial,
               "file": str(path) if path.exists() else None, "accepted": False,
               "interrupted": True, "quality": ["interrupted by the operator"],
               "mean_cadence_rpm": (summary or {}).get("mean_cadence_rpm"),
               "lost_samples": (summary or {}).get("drops"),
               "time": dt.datetime.now(dt.UTC).isoformat()})
    log(f"  interrupted: {t.c.name} trial {t.trial} kept as {path.name}, recorded as "
        "interrupted; run the same command again to resume with the next trial")


def _adopt_leftovers(proto: Protocol, subject: str, sdir: Path, state: SessionState,
                     log: Callable[[str], None]) -> list[str]:
    """Recordings of this subject's trials that ``session.json`` does not name: what a
    killed session left.  Each is kept, recovered first if it was never finalised, and
    recorded as interrupted, so that the session goes on with the next trial number.
    Returns what was done, a sentence each."""
    from pipeline.mcap_file import MCAP_MAGIC

    said: list[str] = []
    if not sdir.is_dir():
        return said
    known = state.files()
    for c in proto.conditions:
        prefix = trial_stem(proto.study, subject, c.name, 0)[:-2]
        for f in sorted(sdir.glob(f"{prefix}[0-9][0-9].mcap")):
            if f.name in known:
                continue
            trial = int(f.stem[len(prefix):])
            with open(f, "rb") as fh:
                fh.seek(max(f.stat().st_size - len(MCAP_MAGIC), 0))
                finalised = fh.read() == MCAP_MAGIC
            entry: dict[str, Any] = {"condition": c.name, "trial": trial, "file": str(f),
                                     "accepted": False, "interrupted": True,
                                     "quality": ["the session was killed during the trial"],
                                     "time": dt.datetime.now(dt.UTC).isoformat()}
            if finalised:
                said.append(f"{f.name}: left by a session that stopped before recording it "
                            "in session.json; kept as it is and recorded as interrupted")
            else:
                from daq.recover import recover

                fixed = f.with_name(f"{f.stem}.recovered.mcap")
                if fixed.exists():
                    raise InputDataError(f"{fixed}: exists and is not in session.json: "
                                         "refusing to touch it")
                r = recover(f, fixed)
                span = ((r.last_log_time_ns - r.first_log_time_ns) / 1e9
                        if r.first_log_time_ns is not None and r.last_log_time_ns is not None
                        else 0.0)
                entry.update(file=str(fixed), original=str(f), recovered_messages=r.messages)
                said.append(f"{f.name}: left unfinalised by a session that was killed; "
                            f"recovered {r.messages} messages ({span:.1f} s) into "
                            f"{fixed.name}, the original kept; recorded as interrupted")
            log(said[-1])
            state.add(entry)
    return said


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


def _enter_then(ask: Callable[[str], str], go: threading.Event) -> None:
    """The operator's Enter, or a session/start request: whichever comes first."""
    try:
        ask("")
    except EOFError:
        return
    go.set()
