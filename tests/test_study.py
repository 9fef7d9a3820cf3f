"""Protocol-driven sessions on the virtual rig, and the study-level analysis."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from contract.errors import ConfigError
from ergorig.main import main
from rig.trials import run_session
from study.analysis import analyze_study
from study.protocol import load_protocol

SHIPPED = Path(__file__).resolve().parents[1] / "deploy" / "study" / "table1.yaml"


def _protocol(tmp_path: Path, **changes) -> Path:
    doc = yaml.safe_load(SHIPPED.read_text())
    for c in doc["conditions"]:
        c["duration_s"] = 20
    doc.update(changes)
    p = tmp_path / "protocol.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def _meta(path: Path) -> dict[str, str]:
    with open(path, "rb") as fh:
        return dict(next(make_reader(fh).iter_metadata()).metadata)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_three_subjects_four_conditions_then_the_study(tmp_path: Path, capsys):
    proto = _protocol(tmp_path)
    _, phash = load_protocol(proto)
    out = tmp_path / "studies"
    for s in ("S01", "S02", "S03"):
        r = run_session(str(proto), s, out, virtual=True, operator="tester",
                        notes="fresh legs", ask=None, log=lambda m: None)
        assert [t["accepted"] for t in r["trials"]] == [True] * 4
    files = sorted((out / "fzd2000").rglob("*.mcap"))
    assert len(files) == 12
    for f in files:
        study, subject, condition, trial = f.stem.split("_")
        assert (study, trial) == ("fzd2000", "t01") and f.parent.name == subject
        md = _meta(f)
        assert md["study"] == "fzd2000" and md["subject"] == subject
        assert md["condition"] == condition and md["trial"] == "1"
        assert md["protocol_hash"] == phash and md["operator_notes"] == "fresh legs"
        assert md["calibration_hash"].startswith("sha256:")
    # The order is randomised per subject, reproducibly, and recorded.
    orders = [json.loads((out / "fzd2000" / s / "session.json").read_text())["order"]
              for s in ("S01", "S02", "S03")]
    assert all(sorted(o) == ["ergo60", "ergo75", "road60", "road75"] for o in orders)
    assert len({tuple(o) for o in orders}) > 1
    # The study: the paper's findings, each subject's contribution, a report.
    assert main(["study", "analyze", str(out / "fzd2000"), "--report", str(tmp_path / "rep"),
                 "--workers", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["analysed"] == 12 and not res["failed"]
    assert all(f["passed"] for f in res["findings"])
    assert {c["a"] + "/" + c["b"] for c in res["comparisons"]} == {"road60/ergo60",
                                                                 "road75/ergo75"}
    assert all(len(c["per_subject_deg"]) == 3 for c in res["comparisons"])
    html = (tmp_path / "rep" / "index.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "S02" in res["conditions"]["road60"][
        "subjects"]
    assert (tmp_path / "rep" / "conditions.csv").read_text().count("\n") == 5


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_interrupted_session_resumes_without_losing_or_duplicating(tmp_path: Path):
    proto = _protocol(tmp_path)
    out = tmp_path / "studies"

    def interrupt_at_third(msg: str) -> None:
        if msg.startswith("[3/4]"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_session(str(proto), "S04", out, virtual=True, operator="t", notes="", ask=None,
                    log=interrupt_at_third)
    first = {p: hashlib.sha256(p.read_bytes()).hexdigest()
             for p in (out / "fzd2000" / "S04").glob("*.mcap")}
    assert len(first) == 2
    r = run_session(str(proto), "S04", out, virtual=True, operator="t", notes="", ask=None,
                    log=lambda m: None)
    files = sorted((out / "fzd2000" / "S04").glob("*.mcap"))
    assert len(files) == 4 and len({f.stem.split("_")[2] for f in files}) == 4
    assert all(hashlib.sha256(p.read_bytes()).hexdigest() == h for p, h in first.items())
    assert len([t for t in r["trials"] if t["accepted"]]) == 4


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_trial_failing_its_quality_check_is_redone_and_listed(tmp_path: Path, capsys):
    proto = _protocol(tmp_path, quality={"cadence_tolerance_rpm": 0.0001})
    doc = yaml.safe_load(proto.read_text())
    doc["conditions"] = doc["conditions"][:1]
    proto.write_text(yaml.safe_dump(doc))
    out = tmp_path / "studies"
    r = run_session(str(proto), "S01", out, virtual=True, operator="t", notes="", ask=None,
                    log=lambda m: None, max_redos=1)
    assert [t["accepted"] for t in r["trials"]] == [False, False]
    assert "cadence" in r["trials"][0]["quality"][0]
    res = analyze_study(out / "fzd2000")
    assert len(res["failed"]) == 2 and all("cadence" in f["reason"] for f in res["failed"])


def test_bad_protocols_get_clear_errors(tmp_path: Path):
    cases = {"conditions": [{"name": "a", "inertia_kgm2": 5.2, "cadence_rpm": 60,
                             "colour": "red"}],
             "subjects": {"ids": ["S01"], "scheme": "S{n}"}}
    for key, bad in cases.items():
        p = _protocol(tmp_path, **{key: bad})
        with pytest.raises(ConfigError) as e:
            load_protocol(p)
        assert str(p) in str(e.value) and key in str(e.value)
    p = _protocol(tmp_path)
    doc = yaml.safe_load(p.read_text())
    doc["conditions"].append(doc["conditions"][0])
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match="unique"):
        load_protocol(p)
    with pytest.raises(ConfigError, match="not in this study"):
        run_session(str(_protocol(tmp_path)), "X99", tmp_path, virtual=True, operator="t",
                    notes="", ask=None, log=lambda m: None)


@pytest.mark.timeout(200)
def test_session_control_over_zenoh_under_the_control_acl(tmp_path: Path):
    """Another lab tool drives and annotates a session: start past the prompt, mark,
    stop a trial early — as an operator; a reader is refused."""
    import socket
    import threading
    import time

    from daq.config import ControlApiConfig
    from daq.control_api import request
    from study.session import SessionControl
    from tests.helpers import mcap_channel

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{so.getsockname()[1]}"
    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d\noperator:op\nreader:rd\n")
    users.chmod(0o600)      # plaintext passwords: a readable file is refused
    ctl = SessionControl(ControlApiConfig(enabled=True, users_file=str(users)), "virtual", ep)
    proto = _protocol(tmp_path)
    doc = yaml.safe_load(proto.read_text())
    doc["conditions"] = doc["conditions"][:1]
    doc["conditions"][0].update(duration_s=30, warmup_s=2)
    proto.write_text(yaml.safe_dump(doc))
    res: dict = {}
    lines: list[str] = []
    blocked = threading.Event()

    def ask(prompt: str) -> str:    # an operator who never presses Enter, and will not redo
        if "Redo" in prompt:
            return "n"
        blocked.wait(60)
        return ""

    th = threading.Thread(target=lambda: res.update(run_session(
        str(proto), "S01", tmp_path / "st", virtual=True, operator="t", notes="", ask=ask,
        log=lines.append, control=ctl, max_redos=0)))
    th.start()
    try:
        while True:     # readiness: the session answers, and waits for its start
            st = request(ep, "virtual", "session/status", {}, "operator", "op")
            if st["accepted"] and st["session"]["phase"] == "waiting":
                break
            time.sleep(0.05)
        assert st["accepted"] and st["session"]["phase"] == "waiting"
        assert request(ep, "virtual", "session/start", {}, "reader", "rd")["refused_by"] == "acl"
        assert request(ep, "virtual", "session/start", {}, "operator", "op")["accepted"]
        while not request(ep, "virtual", "session/mark", {"label": "sprint"}, "operator",
                          "op")["accepted"]:
            time.sleep(0.05)    # readiness: refused until the trial's daemon records
        assert request(ep, "virtual", "session/stop", {}, "operator", "op")["accepted"]
        th.join(timeout=60)
    finally:
        blocked.set()
        ctl.close()
    (t,) = res["trials"]
    assert t["accepted"] is False and "stopped early" in t["quality"][-1]
    ev = mcap_channel(Path(t["file"]), "/events")
    assert any(e.get("event") == "mark" and e.get("label") == "sprint" for e in ev)


@pytest.mark.timeout(120)
def test_a_session_on_a_lab_rig_runs_the_daemon_on_the_configured_bus(tmp_path: Path):
    """The rig here is the simulator on its own bus (as hardware would be); the session
    runs the daemon on the configured bus, with the rig's calibration, per trial."""
    import threading
    import uuid

    import can

    from rig.virtual import load_sim_config, write_virtual_calibration
    from sim_hw.rig import VirtualRig
    from sim_hw.runner import SimRunner

    ch = f"lab-{uuid.uuid4().hex[:8]}"
    sim = load_sim_config(None, {"rig_id": "lab1"})
    cal = write_virtual_calibration(sim, "lab1", tmp_path)
    rig_cfg = tmp_path / "rig.yaml"
    rig_cfg.write_text(yaml.safe_dump({"rig_id": "lab1", "bus": {"interface": "virtual",
                                                                 "channel": ch},
                                       "zenoh": {"enabled": False},
                                       "calibration": {"file": str(cal)}}))
    proto = _protocol(tmp_path)
    doc = yaml.safe_load(proto.read_text())
    doc["conditions"] = doc["conditions"][:1]
    doc["conditions"][0]["duration_s"] = 14
    proto.write_text(yaml.safe_dump(doc))
    bus = can.Bus(interface="virtual", channel=ch)
    stop = threading.Event()
    runner = SimRunner(VirtualRig(sim, keep_truth=False), bus, realtime=True, stop=stop)
    runner.start()
    said: list[str] = []
    try:
        r = run_session(str(proto), "S01", tmp_path / "st", virtual=False, operator="t",
                        notes="lab", ask=None, log=said.append, config=str(rig_cfg))
    finally:
        stop.set()
        runner.join()
        bus.shutdown()
    assert len(r["trials"]) == 1, r["trials"]
    (t,) = r["trials"]
    assert t["accepted"], t
    md = _meta(Path(t["file"]))
    assert md["rig_id"] == "lab1" and md["study"] == "fzd2000" and md["uncalibrated"] == "false"
    assert Path(t["file"]).name == f"fzd2000_S01_{doc['conditions'][0]['name']}_t01.mcap"
    # The operator sees the trial going (issue #42: 30 s of silence), in data time.
    ticks = [m for m in said if m.lstrip().startswith("recording")]
    assert ticks and all("/14 s: cadence" in m for m in ticks), said
    assert "rpm" in ticks[-1] and "0 lost" in ticks[-1]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_study_analysis_on_a_dask_cluster(tmp_path: Path):
    """The same analysis through a Dask distributed scheduler (here a local cluster on
    loopback, as a lab server's would be reached)."""
    from distributed import LocalCluster

    proto = _protocol(tmp_path)
    doc = yaml.safe_load(proto.read_text())
    doc["conditions"] = [c for c in doc["conditions"] if c["name"] in ("road60", "ergo60")]
    proto.write_text(yaml.safe_dump(doc))
    out = tmp_path / "studies"
    run_session(str(proto), "S01", out, virtual=True, operator="t", notes="", ask=None,
                log=lambda m: None)
    seen: list[int] = []
    # dashboard_address=None means 8787, which another test's cluster may hold at
    # the same moment: a port of its own, as batch.run gives its clusters.
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", processes=True) as cluster:
        res = analyze_study(out / "fzd2000", scheduler=cluster.scheduler_address,
                            progress=lambda i, n, w: seen.append(i))
    assert res["analysed"] == 2 and seen == [1, 2]
    assert [f["passed"] for f in res["findings"]] == [True, True]


@pytest.mark.parametrize("path", sorted((Path(__file__).parent.parent / "deploy" / "study")
                                        .glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_protocol_holds_table1s_conditions(path: Path):
    """The paper's Table 1: 101.6 (emulated road) or 5.2 kg·m² (Monark), at 60 rpm
    with 20.7 N·m (130 W) or at 75 rpm with 28.7 N·m (225 W)."""
    from contract import paper

    proto, _ = load_protocol(path)
    table1 = {60: (paper.T_EFF_60RPM, 130.0), 75: (paper.T_EFF_75RPM, 225.0)}
    for c in proto.conditions:
        assert c.inertia_kgm2 in (paper.I_EFF_ROAD, paper.I_EFF_MONARK), c.name
        T, watts = table1[round(c.cadence_rpm)]
        assert c.T_Eff_Nm == T, c.name
        assert c.T_Eff_Nm * c.cadence_rpm * 2 * math.pi / 60 == pytest.approx(watts, rel=0.01)


def _session_files(sdir: Path) -> list[Path]:
    return sorted(p for p in sdir.glob("*.mcap"))


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(300)
@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_a_session_stopped_mid_trial_resumes_with_the_same_command(tmp_path: Path, how: str):
    """Issue #42: Ctrl-C during a trial left its MCAP without a footer, and the same
    command then refused ("…_t01.mcap exists and is not in session.json"); with
    --scripted --realtime the signal was ignored and the session went on.  Stopped by
    SIGINT, the trial is finalised, kept and recorded as interrupted, and the run exits
    130; killed by SIGKILL, the next run recovers the file beside it and says so.  Either
    way the same command then completes the session, with the next trial number."""
    import signal
    import subprocess
    import sys
    import time

    from pipeline.recording import read_mcap
    from tests.helpers import Processes

    doc = yaml.safe_load(SHIPPED.read_text())
    doc["conditions"] = doc["conditions"][:2]
    for c in doc["conditions"]:
        c["duration_s"], c["warmup_s"] = 8, 1
    proto = tmp_path / "protocol.yaml"
    proto.write_text(yaml.safe_dump(doc))
    out = tmp_path / "studies"
    cmd = [sys.executable, "-m", "ergorig.main", "session", "run", "--protocol", str(proto),
           "--subject", "S01", "--virtual", "--scripted", "--realtime", "--out", str(out),
           "--json"]
    sdir = out / doc["study"] / "S01"
    with Processes(tmp_path) as procs:
        p = procs.start(cmd)
        # Readiness: the first trial's recording has begun, and holds a second of data.
        while not (_session_files(sdir) and _session_files(sdir)[0].stat().st_size > 200_000):
            assert p.poll() is None, p.stderr.read()
            time.sleep(0.05)
        p.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGKILL)
        _, err = p.communicate()
    first = _session_files(sdir)[0]
    if how == "SIGINT":
        assert p.returncode == 130, err
        state = json.loads((sdir / "session.json").read_text())
        (entry,) = state["trials"]
        assert entry["interrupted"] and not entry["accepted"] and entry["file"] == str(first)
        assert read_mcap(first).duration_s > 0.5          # finalised: it reads as it is
    else:
        assert p.returncode == -signal.SIGKILL
        assert not (sdir / "session.json").exists()
    kept = first.read_bytes()
    again = subprocess.run(cmd, capture_output=True, text=True, env=procs.env, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    state = json.loads((sdir / "session.json").read_text())
    assert first.read_bytes() == kept                     # never touched
    trials = [(t["condition"], t["trial"], t["accepted"]) for t in state["trials"]]
    c1, c2 = (c["name"] for c in doc["conditions"])
    order = json.loads(again.stdout)["order"]
    assert (order[0], 1, False) == trials[0]              # the stopped one, kept as such
    assert {(c, a) for c, _n, a in trials if a} == {(c1, True), (c2, True)}
    assert (order[0], 2, True) in trials                  # redone under the next number
    if how == "SIGKILL":
        (said,) = json.loads(again.stdout)["adopted"]
        assert "recovered" in said and state["trials"][0]["original"] == str(first)
        assert read_mcap(state["trials"][0]["file"]).duration_s > 0.5


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(300)
def test_ctrl_c_stops_a_study_analysis_and_keeps_what_was_finished(tmp_path: Path):
    """Issue #42: `study analyze` took 39–46 s to exit after Ctrl-C: Dask's process pool
    finished every trial already queued first.  Now it stops there, exits 130, and its
    results table (the batch service's, issue #44) holds each trial finished by then,
    once (the time it takes is a figure in docs/performance.md, not an assertion)."""
    import re
    import signal
    import sys

    import pyarrow.parquet as pq

    from tests.helpers import Processes

    proto = _protocol(tmp_path)
    out = tmp_path / "studies"
    run_session(str(proto), "S01", out, virtual=True, operator="t", notes="", ask=None,
                log=lambda m: None)
    results = tmp_path / "results"
    with Processes(tmp_path) as procs:
        p = procs.start([sys.executable, "-m", "ergorig.main", "study", "analyze",
                         str(out / "fzd2000"), "--workers", "2", "--results", str(results)])
        first = ""
        while not first.startswith("[1/4]"):   # readiness: one trial analysed
            first = p.stderr.readline()
            assert first, p.stderr.read()
        p.send_signal(signal.SIGINT)
        _, rest = p.communicate()
    assert p.returncode == 130, rest
    finished = 1 + len(re.findall(r"^\[(\d+)/4\]", rest, re.M))
    table = pq.read_table(results / "results.parquet").to_pylist()
    assert len(table) == finished, rest
    assert len({r["content_hash"] for r in table}) == finished
    assert all(r["status"] == "done" and Path(r["json_path"]).exists() for r in table)
