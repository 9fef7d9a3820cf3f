"""The lab user's day (issue: a calibration that finishes, commands that say
what they mean): each test provokes one of the reported defects."""

from __future__ import annotations

import datetime as dt
import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.files import load_calibration
from calibration.ui import ConsoleOperator
from calibration.wizard import (
    MAX_WINDOW_SAMPLES,
    Plan,
    PlanPoint,
    Point,
    Result,
    RigLink,
    Wizard,
    fit_summary,
    format_value,
    instruction,
    write_file,
)
from contract.errors import CalibrationError, ConfigError
from ergorig.main import main
from tests.helpers import NoTransport, sigint_as_from_a_terminal

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE_CAL = ROOT / "deploy" / "calibration" / "example-rig.yaml"


def _run(capsys, *argv: str) -> tuple[int, dict]:
    code = main([*argv, "--json"])
    out = capsys.readouterr().out
    return code, (json.loads(out) if out.strip() else {})


# --------------------------------------------------------------------------- the wizard
def test_the_wizards_buffers_are_bounded_and_forget_the_last_point():
    link = RigLink(NoTransport(), "virtual", max_samples=5000)
    for k in range(0, 50_000, 100):
        seq = np.arange(k, k + 100)
        link.ingest("crank/torque", {"seq": seq.tolist(), "t": (seq / 1000).tolist(),
                                     "value": [20.0] * 100})
        link.ingest("crank/residual", {"seq": seq.tolist(), "value": [0.0] * 100})  # not kept
    assert link.held_samples() <= 5000
    assert link.latest_seq() == 49_999
    assert link.arrays("crank/torque")["seq"][-1] == 49_999
    link.forget_before(49_950)
    assert link.arrays("crank/torque")["seq"][0] >= 49_900      # whole batches only
    assert MAX_WINDOW_SAMPLES >= 40 * 3 * 1000                   # 40 cycles at 20 rpm


def test_a_point_that_cannot_settle_fails_with_its_reason():
    link = RigLink(NoTransport(), "virtual")
    link.ingest("status", {"tdc_offset_deg": 0.0})
    seq = np.arange(0, 12_000)
    moving = (seq * 0.36) % 360        # a crank that never holds still
    link.ingest("crank/angle", {"seq": seq.tolist(), "t": (seq / 1000).tolist(),
                                "value": moving.tolist()})
    link.ingest("crank/torque", {"seq": seq.tolist(), "t": (seq / 1000).tolist(),
                                 "value": [0.0] * len(seq)})

    class Quiet:
        def progress(self, text, fraction):
            pass

    wiz = Wizard(link, Quiet(), I_Eff=101.6)   # type: ignore[arg-type]
    plan = Plan(kind="tdc", max_wait_s=5.0, points=[{}])
    with pytest.raises(CalibrationError, match=r"did not settle within 5 s \(hold the crank"):
        wiz._measure("tdc", 0, plan)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_unattended_pot_calibration_with_wind_and_another_curve_finishes_small(tmp_path: Path,
                                                                               capsys):
    """The shipped plan, wind friction on and a true curve of its own: the run ends,
    its memory stays under 300 MB, the curve is recovered within 2 % FS, and the
    result covers Table 1 (plan ergometer gives a setpoint for 28.7 N·m)."""
    truth = (2.0, 7.0, 0.6)
    wind = 0.01
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"drive": {"wind_c2": wind}, "brake": {"pot_curve": truth}}))
    out = tmp_path / "cal.yaml"
    # The peak of this process alone: VmHWM starts afresh at exec, whereas Linux
    # carries ru_maxrss over from the parent (here the test worker, itself large).
    code = ("import json, re, sys; from ergorig.main import main; "
            "rc = main(sys.argv[1:]); "
            "hwm = int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read())[1]); "
            "print(json.dumps({'rc': rc, 'maxrss_kB': hwm}), file=sys.stderr)")
    p = subprocess.run([sys.executable, "-c", code, "calibrate", "pot", "--rig", "virtual",
                        "--scripted", "--plan", str(ROOT / "deploy/calibration/pot-plan.yaml"),
                        "--sim-config", str(sim), "--calibration", str(out), "--json"],
                       capture_output=True, text=True, cwd=ROOT)
    tail = json.loads(p.stderr.strip().splitlines()[-1])
    assert tail["rc"] == 0, p.stderr[-2000:]
    assert tail["maxrss_kB"] < 300 * 1024, tail
    res = json.loads(p.stdout)
    assert "cadence" in res["form"]
    cal = load_calibration(out, rig_id="virtual")
    v = np.linspace(*res["valid_range_V"], 40)
    for rpm in (60.0, 90.0):
        w = rpm * 2 * np.pi / 60
        true = truth[0] + truth[1] * v + truth[2] * v ** 2 + wind * w ** 2
        err = np.abs(cal.t_eff(v, np.full_like(v, w)) - true).max() / res["full_scale_Nm"]
        assert err * 100 < 2.0, (rpm, err)
    assert os.stat(out).st_mode & 0o777 == 0o640
    # Table 1's conditions fall inside what was calibrated.
    for cadence in ("60", "75"):
        assert main(["plan", "ergometer", "--calibration", str(out), "--gear", "52/17",
                     "--cadence", cadence, "--json"]) == 0
        plan = json.loads(capsys.readouterr().out)
        assert plan["pot_setpoint_V"] is not None, plan["pot_note"]


def _doc(date: str) -> dict:
    d = yaml.safe_load(EXAMPLE_CAL.read_text())
    d["date"] = date
    return d


def test_a_fresh_tare_does_not_make_an_old_pot_curve_look_new(tmp_path: Path, capsys):
    path = tmp_path / "cal.yaml"
    old = (dt.datetime.now(dt.UTC) - dt.timedelta(days=400)).replace(microsecond=0)
    path.write_text(yaml.safe_dump({**_doc(old.isoformat()), "rig_id": "virtual"}))
    prev = yaml.safe_load(path.read_text())
    tare = Result("tare", [], {"offsets_N": [1.0, 2.0, 3.0, 4.0]},
                  {"offsets_N": [1.0, 2.0, 3.0, 4.0]})
    write_file(path, "virtual", "tester", tare, prev)
    cal = load_calibration(path, rig_id="virtual")
    assert cal.age_days("tare") < 1 and cal.age_days("pot") > 399
    assert cal.model.tare is not None and cal.model.tare.operator == "tester"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    with pytest.raises(CalibrationError, match=r"\[pot.date\].*pot calibration is 400 days"):
        load_calibration(path, rig_id="virtual", max_age_days=180)
    # Only the sections in use are checked: the tare alone is in date.
    load_calibration(path, rig_id="virtual", max_age_days=180, sections=("tare",),
                     require_pot=False)
    # plan ergometer refuses the expired pot curve, as the daemon does.
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"rig_id": "virtual", "calibration": {"file": str(path)}}))
    code, out = _run(capsys, "plan", "ergometer", "--config", str(rig), "--gear", "52/17",
                     "--cadence", "60")
    assert code == 2 and "400 days old" in out["error"] and "--uncalibrated" not in out["error"]


def test_numbers_are_shown_as_measured():
    assert format_value("offset_deg", -1.592e-12) == "0.000"
    assert format_value("pot_V", 2.5) == "2.500"
    assert format_value("angle_deg", 65.3012) == "65.301"
    assert format_value("cadence_change_rpm", 0.123) == "+0.12"
    assert fit_summary({"offsets_N": [1.0, -2.0, 0.5, 0.0]}) == \
        "offsets +1.00, -2.00, +0.50, +0.00 N"
    assert "K_Eff 3012 N·m/rad" in fit_summary({"K_Eff": 3012.2, "r2": 0.99})
    said = fit_summary({"form": "linear", "validation_error_pct_fs": 0.8, "r2": 0.999})
    assert "validation_error_pct_fs" not in said and "held-out error 0.80 % of full scale" in said
    # Every value a point holds has a heading with its unit in the review table.
    from calibration.wizard import HEADINGS
    assert {"pot_V", "T_Eff_Nm", "cadence_rpm", "cadence_change_rpm", "angle_deg", "torque_Nm",
            "offset_deg", "fn_r", "ft_r", "fn_l", "ft_l"} <= set(HEADINGS)
    assert all("(" in h for h in HEADINGS.values())


def test_the_wizard_takes_the_words_it_offers_and_says_what_a_wrong_key_is():
    import io

    from rich.console import Console

    buf = io.StringIO()
    answers = iter(["x", "skip", "", "q", "nope", "n"])
    op = ConsoleOperator(Console(file=buf, force_terminal=False), lambda p: next(answers),
                         interactive=True)
    assert op.problem("unsteady") == "skip"       # after 'x' is answered, not silently re-asked
    assert "'x' is not an answer here: type redo (r), skip (s), quit (q)" in buf.getvalue()
    pt = Point({"offset_deg": 0.1}, "encoder reads 0.100° at TDC")
    assert op.review_point(pt) == "accept"        # Enter takes the default
    assert op.review_point(pt) == "quit"
    assert op.confirm_write("fit: …") is False    # 'nope' re-asked, then 'n'
    assert "'nope' is not an answer here" in buf.getvalue()
    assert instruction("stiffness", PlanPoint(torque_Nm=0)).count("feet off") == 1


def test_the_prompts_go_where_the_console_writes(capsys):
    import io

    from rich.console import Console

    from calibration.ui import console_ask

    buf = io.StringIO()
    import sys as _sys
    old = _sys.stdin
    _sys.stdin = io.StringIO("\n")
    try:
        console_ask(Console(file=buf), "Press Enter when ready ")
    finally:
        _sys.stdin = old
    assert buf.getvalue() == "Press Enter when ready " and capsys.readouterr().out == ""


def test_piped_answers_are_announced_and_their_end_writes_nothing():
    from rich.console import Console

    c = Console(file=open(os.devnull, "w"), force_terminal=False)   # noqa: SIM115
    try:
        answers = iter(["\n"])

        def ask(prompt: str) -> str:
            try:
                return next(answers)
            except StopIteration:
                raise EOFError from None

        op = ConsoleOperator(c, ask, interactive=False)
        op.instruct(1, 1, "hold still", PlanPoint())
        with pytest.raises(CalibrationError, match="standard input ended"):
            op.review_point(Point({"offset_deg": 0.1}, "encoder reads 0.100° at TDC"))
    finally:
        c.file.close()


def test_the_wait_redraws_one_line_on_a_terminal():
    import io

    from rich.console import Console

    buf = io.StringIO()
    op = ConsoleOperator(Console(file=buf, force_terminal=True, width=100), lambda p: "",
                         interactive=True)
    for i in range(5):
        op.progress(f"{i}/10 whole cycles", i / 10)
    op.progress("10/10 whole cycles, steady", 1.0)
    text = buf.getvalue()
    assert text.count("\r\x1b[2K") == 6 and text.count("\n") == 0    # one line, redrawn
    assert text.endswith("10/10 whole cycles, steady")


@pytest.mark.slow
def test_a_target_cadence_far_from_every_cycle_is_warned(tmp_path: Path, capsys):
    from rig.virtual import run_virtual_rig

    s = run_virtual_rig(16.0, tmp_path / "rec", realtime=False,
                        overrides={"zenoh": {"enabled": False}})
    code, out = _run(capsys, "analyze", s["mcap"], "--target-cadence", "120")
    assert code == 0
    assert any("target cadence 120 rpm" in w and "60." in w for w in out["warnings"])
    code, out = _run(capsys, "analyze", s["mcap"], "--target-cadence", "60")
    assert code == 0 and not [w for w in out["warnings"] if "cadence" in w]


@pytest.mark.slow
def test_piped_stdin_is_said_up_front(tmp_path: Path):
    p = subprocess.run([sys.executable, "-m", "ergorig.main", "calibrate", "tdc", "--rig",
                        "virtual", "--virtual", "--calibration", str(tmp_path / "c.yaml")],
                       input="", capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2, p.stderr
    assert "standard input is not a terminal" in p.stdout
    assert "standard input ended" in p.stderr
    assert not (tmp_path / "c.yaml").exists()
    # Under --json the prompts and notes go to stderr: stdout is the one JSON object.
    p = subprocess.run([sys.executable, "-m", "ergorig.main", "calibrate", "tdc", "--rig",
                        "virtual", "--virtual", "--json", "--calibration", str(tmp_path / "c.yaml")],
                       input="", capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and json.loads(p.stdout)["exit_code"] == 2, p.stdout
    assert "Press Enter" in p.stderr and "standard input is not a terminal" in p.stderr


# --------------------------------------------------------------------------- commands
@pytest.mark.parametrize("argv, says", [
    (["plan", "road", "--gear", "52/17", "--cadence", "60", "--rider-mass", "-5"], "rider-mass"),
    (["plan", "road", "--gear", "52/17", "--cadence", "60", "--model", "martin", "--grade", "5"],
     "grade"),
    (["plan", "road", "--gear", "52/17", "--cadence", "60", "--model", "martin", "--wind", "500"],
     "wind"),
    (["plan", "road", "--gear", "52/17", "--cadence", "60", "--model", "martin",
      "--wheel-radius", "0"], "wheel-radius"),
    (["plan", "equivalent", "--inertia", "5.2", "--cadence", "90", "--power", "-1"], "power"),
    (["analyze", "x.mcap", "--target-cadence", "500"], "target-cadence"),
    (["analyze", "x.mcap", "--target-cadence", "-5"], "target-cadence"),
    (["analyze", "x.mcap", "--torque-budget", "-1"], "torque-budget"),
    (["daq", "run", "--config", "x.yaml", "--subject", "../evil"], "subject"),
    (["session", "run", "--protocol", "p.yaml", "--subject", "S 03/x"], "subject"),
    (["control", "scenario", "--rig", "lab1", "--grade", "nan"], "grade"),
])
def test_physically_meaningless_options_are_refused(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert says in capsys.readouterr().err


def test_a_plan_beyond_any_rider_is_refused(capsys):
    code, out = _run(capsys, "plan", "road", "--gear", "52/11", "--cadence", "200", "--model",
                     "martin", "--grade", "0.2")
    assert code == 2 and "more than a rider produces" in out["error"]


@pytest.mark.parametrize("value", ["nan", "inf", "-3"])
def test_bad_setpoints_are_refused_before_sending(value, capsys):
    code, out = _run(capsys, "control", "setpoint", value, "--rig", "lab1", "--control",
                     "tcp/127.0.0.1:9")
    assert code == 2 and "expected a T_Eff from 0 to 100" in out["error"]


def test_a_json_true_is_not_a_setpoint():
    from daq.control_api import ControlServer

    class Ctl:
        got = "untouched"

        def set_setpoint(self, v):
            self.got = v

    class D:
        control = Ctl()

    class Transport:
        def declare_queryable(self, key, cb):
            return None

    srv = ControlServer(Transport(), "lab1", D())   # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="T_Eff_Nm True"):
        srv.handle("setpoint", {"T_Eff_Nm": True})
    assert D.control.got == "untouched"


def test_control_to_nothing_says_nothing_is_listening(capsys, free_port: int):
    code, out = _run(capsys, "control", "resume", "--rig", "lab1", "--control",
                     f"tcp/127.0.0.1:{free_port}", "--user", "op")
    assert code == 3
    assert "nothing is listening" in out["reason"] and "credentials" not in out["reason"]


def test_hints_are_true_of_the_situation(tmp_path: Path, capsys):
    code, out = _run(capsys, "export", str(tmp_path / "missing.mcap"), "--csv",
                     str(tmp_path / "o.csv"))
    assert code == 2 and "no such recording" in out["error"] and "recover" not in out["error"]
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    code, out = _run(capsys, "analyze", str(empty))
    assert code == 2 and "empty (0 bytes)" in out["error"] and "()" not in out["error"]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    code, out = _run(capsys, "analyze", str(junk))
    assert code == 2 and "not an MCAP file" in out["error"] and "recover" not in out["error"]


def test_outputs_are_checked_before_the_work(tmp_path: Path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("keep me")
    code, out = _run(capsys, "analyze", str(tmp_path / "missing.mcap"), "--report", str(notes))
    assert code == 2 and "not a directory" in out["error"]
    code, out = _run(capsys, "export", str(tmp_path / "missing.mcap"), "--asc",
                     str(tmp_path / "x.blf"))
    assert code == 2


def _small_recording(tmp_path: Path) -> Path:
    from rig.virtual import run_virtual_rig

    s = run_virtual_rig(1.0, tmp_path / "rec", realtime=False,
                        overrides={"zenoh": {"enabled": False}})
    return Path(s["mcap"])


def test_no_command_writes_over_an_existing_file(tmp_path: Path, capsys):
    rec = _small_recording(tmp_path)
    before = rec.read_bytes()
    # Its own input, even with --force.
    for flag in ("--csv", "--candump", "--asc"):
        code, out = _run(capsys, "export", str(rec), flag, str(rec), "--force")
        assert code == 2, flag
    code, out = _run(capsys, "recover", str(rec), "-o", str(rec), "--force")
    assert code == 2 and "input" in out["error"]
    assert rec.read_bytes() == before
    # An existing file (here a calibration beside the CSV's sidecar name).
    cal = tmp_path / "x.yaml"
    cal.write_text("precious: true\n")
    code, out = _run(capsys, "export", str(rec), "--csv", str(tmp_path / "x.csv"))
    assert code == 2 and "--force" in out["error"]
    assert cal.read_text() == "precious: true\n" and not (tmp_path / "x.csv").exists()
    log = tmp_path / "frames.log"
    log.write_text("old\n")
    code, out = _run(capsys, "export", str(rec), "--candump", str(log))
    assert code == 2 and log.read_text() == "old\n"
    code, out = _run(capsys, "export", str(rec), "--candump", str(log), "--force")
    assert code == 0 and out["candump_frames"] > 0
    # recover --force replaces only once the new file is whole.
    dst = tmp_path / "r.mcap"
    dst.write_bytes(b"old")
    assert _run(capsys, "recover", str(rec), "-o", str(dst))[0] == 2
    assert _run(capsys, "recover", str(rec), "-o", str(dst), "--force")[0] == 0
    assert dst.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_every_documented_exit_code_is_produced(tmp_path: Path, capsys, free_port: int):
    """docs/cli.md: 0 done, 1 a check or analysis could not proceed, 2 bad input,
    3 the environment (bus, network), 130 interrupted."""
    doc = (ROOT / "docs" / "cli.md").read_text()
    for code in ("| 0 |", "| 1 |", "| 2 |", "| 3 |", "| 130 |"):
        assert code in doc
    assert main(["plan", "table2", "--json"]) == 0
    capsys.readouterr()
    # 1: an analysis that cannot proceed (two seconds hold no ten cycles).
    csv = tmp_path / "short.csv"
    t = np.arange(2000) / 1000
    np.savetxt(csv, np.column_stack([t, (360 * t) % 360, 20 + 0 * t]), delimiter=",",
               header="t_s,crank_angle_deg,crank_torque_Nm", comments="")
    csv.with_suffix(".yaml").write_text(yaml.safe_dump(
        {"sample_rate_hz": 1000, "model": {"I_Eff": 101.6, "T_Eff": 20.7}}))
    code, out = _run(capsys, "analyze", str(csv))
    assert code == 1, out
    # 2: bad input.
    assert _run(capsys, "daq", "run", "--config", str(tmp_path / "none.yaml"))[0] == 2
    # 3: the environment: a CAN adapter that is not there.
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"rig_id": "lab1", "zenoh": {"enabled": False},
                                   "bus": {"interface": "socketcan", "channel": "nocan9"},
                                   "recording": {"directory": str(tmp_path / "rec")}}))
    code, out = _run(capsys, "daq", "run", "--config", str(rig), "--uncalibrated")
    assert code == 3 and "cannot open CAN bus" in out["error"]


def test_ctrl_c_finalises_and_exits_130_and_silence_is_warned(tmp_path: Path):
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"rig_id": "lab1", "zenoh": {"enabled": False},
                                   "bus": {"interface": "virtual", "channel": "silent-rig"},
                                   "recording": {"directory": str(tmp_path / "rec")}}))
    p = subprocess.Popen([sys.executable, "-m", "ergorig.main", "daq", "run", "--config",
                          str(rig), "--uncalibrated", "--json"], cwd=ROOT, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=sigint_as_from_a_terminal)
    try:
        assert p.stderr is not None
        for line in p.stderr:            # readiness: the daemon's own warning
            if "no CAN frames arrived" in line:
                break
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate()
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()
    assert p.returncode == 130
    summary = json.loads(out)
    assert summary["exit_code"] == 130 and summary["source"] == "bus virtual:silent-rig"
    assert any("no CAN frames" in w for w in summary["warnings"])
    assert Path(summary["mcap"]).read_bytes()[-8:] == b"\x89MCAP0\r\n"   # finalised


def _usage(capsys, *args: str) -> dict:
    """A command refused by its argument parser, with --json: exit 2 and one JSON object."""
    with pytest.raises(SystemExit) as e:
        main([*args, "--json"])
    assert e.value.code == 2
    return json.loads(capsys.readouterr().out)


def test_refusals_come_first_and_say_which_option(tmp_path: Path, capsys):
    """Issue #42: these exited 3 with raw OS text (some only after a trial or every
    calibration point had been taken).  Each is now exit 2, naming the option, before
    any work."""
    a_file = tmp_path / "existing.csv"
    a_file.write_text("x")
    code, out = _run(capsys, "virtual-rig", "--duration", "1", "--out", str(a_file),
                     "--no-progress")
    assert code == 2 and "--out" in out["error"] and "not a directory" in out["error"]
    code, out = _run(capsys, "session", "run", "--protocol", str(ROOT / "deploy" / "study" /
                     "table1.yaml"), "--subject", "S01", "--virtual", "--scripted", "--out",
                     str(a_file))
    assert code == 2 and "--out" in out["error"] and not list(tmp_path.glob("**/*.mcap"))
    assert "--display-port" in _usage(capsys, "session", "run", "--protocol", "p.yaml",
                                      "--subject", "S01", "--display-port", "70000")["error"]
    err = _usage(capsys, "virtual-rig", "--zenoh-listen", "tcp/127.0.0.1:99999")["error"]
    assert "--zenoh-listen" in err and "0–65535" in err
    assert "--seed" in _usage(capsys, "discover", "--demo", "--seed", "-1")["error"]
    six = tmp_path / "six.mcap"
    six.write_bytes(b"abcdef")
    for cmd in (["analyze", str(six)], ["export", str(six), "--csv", str(tmp_path / "x.csv")]):
        code, out = _run(capsys, *cmd)
        assert code == 2 and "not an MCAP file" in out["error"] and str(six) in out["error"]
    # A calibration file that cannot be written is said before the first point.
    code, out = _run(capsys, "calibrate", "pot", "--rig", "virtual", "--scripted", "--plan",
                     str(ROOT / "deploy" / "calibration" / "pot-plan.yaml"), "--calibration",
                     str(a_file / "c.yaml"))
    assert code == 2 and "--calibration" in out["error"] and "cannot write" in out["error"]
    # The virtual rig's own true curve never replaces a file it did not write.
    d = tmp_path / "rec"
    d.mkdir()
    mine = d / "true-curve-virtual.yaml"
    mine.write_text("precious: true\n")
    code, out = _run(capsys, "virtual-rig", "--duration", "1", "--out", str(d), "--fast",
                     "--no-progress")
    assert code == 2 and "never replaced" in out["error"]
    assert mine.read_text() == "precious: true\n"
