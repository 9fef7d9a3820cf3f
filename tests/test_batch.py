"""The batch service (issue #44): recordings on Dask, one row each, resumable.

The fast tier runs ``ergorig batch analyze`` on a local cluster; the second
tier (marker ``slow``) runs ``batch discover`` on a real ``dask scheduler``
with two ``dask worker`` processes, one of them killed mid-batch."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml

from batch.table import COLUMNS, Results
from ergorig.main import main
from tests.independent_sim import record

FIXTURE = Path(__file__).parent / "fixtures" / "old-format-2026-12-17.mcap"

pytestmark = [pytest.mark.timeout(600)]


def _archive(d: Path) -> Path:
    """Five recordings in two folders: an MCAP, an interchange CSV, the same CSV with
    another sidecar (other work), a file cut before its footer, a refused sidecar."""
    (d / "site-a").mkdir(parents=True)
    (d / "site-b").mkdir()
    shutil.copy(FIXTURE, d / "site-a" / "rider1.mcap")
    csv = record(d / "site-b" / "lab2.csv", I_Eff=60.0, K=4000.0, C=2.0, rpm=70, seconds=16)
    shutil.copy(csv, d / "site-b" / "lab2-light.csv")
    side = yaml.safe_load(csv.with_suffix(".yaml").read_text())
    side["model"]["I_Eff"] = 30.0
    (d / "site-b" / "lab2-light.yaml").write_text(yaml.safe_dump(side))
    (d / "site-a" / "cut.mcap").write_bytes(FIXTURE.read_bytes()[:4096])
    shutil.copy(csv, d / "site-b" / "bad-sidecar.csv")
    side["model"]["I_Eff"] = -5.0
    (d / "site-b" / "bad-sidecar.yaml").write_text(yaml.safe_dump(side))
    (d / "site-a" / ".hidden.mcap").write_bytes(b"not looked at")
    return d


def _table(res: Path) -> dict[str, dict]:
    rows = pq.read_table(res / "results.parquet").to_pylist()
    assert len(rows) == len({r["source"] for r in rows})
    return {Path(r["source"]).name: r for r in rows}


def test_a_batch_keeps_one_row_each_and_a_rerun_does_no_work(tmp_path: Path, capsys):
    arch = _archive(tmp_path / "archive")
    res = tmp_path / "results"
    args = ["batch", "analyze", str(arch), "--out", str(res), "--workers", "1", "--json"]
    # Some were refused: exit 1, the table says why.
    assert main(args) == 1
    s = json.loads(capsys.readouterr().out)
    assert (s["recordings"], s["done"], s["refused"], s["failed"], s["skipped"]) == (5, 3, 2, 0, 0)
    t = _table(res)
    assert sorted(t) == ["bad-sidecar.csv", "cut.mcap", "lab2-light.csv", "lab2.csv",
                         "rider1.mcap"]
    assert {n: r["status"] for n, r in t.items()} == {
        "bad-sidecar.csv": "refused", "cut.mcap": "refused", "lab2-light.csv": "done",
        "lab2.csv": "done", "rider1.mcap": "done"}
    assert "model.I_Eff" in t["bad-sidecar.csv"]["error"]
    assert "bad-sidecar.yaml" in t["bad-sidecar.csv"]["error"]
    assert "never finalised" in t["cut.mcap"]["error"]
    # The main figures are the analysis's own: the JSON beside is what `analyze --json`
    # prints, and the compliant fit finds the independent simulator's K.
    lab = t["lab2.csv"]
    assert lab["K_Eff"] == pytest.approx(4000, rel=0.1)
    assert lab["compliant_rms_deg"] < lab["rigid_rms_deg"]
    full = json.loads(Path(lab["json_path"]).read_text())
    assert full["models"]["compliant"]["params"]["K_Eff"] == lab["K_Eff"]
    assert t["lab2-light.csv"]["I_Eff"] == 30.0 and lab["I_Eff"] == 60.0
    assert t["lab2-light.csv"]["content_hash"] != lab["content_hash"]
    assert all(r["elapsed_s"] > 0 and r["kind"] == "analyze" for r in t.values())
    # The same rows, as CSV, with the table's columns in order.
    head = (res / "results.csv").read_text().splitlines()[0]
    assert head.replace('"', "").split(",") == list(COLUMNS)

    # The same command again does no work (no cluster is even started).
    assert main(args) == 1
    s2 = json.loads(capsys.readouterr().out)
    assert (s2["skipped"], s2["done"], s2["refused"]) == (5, 0, 0)
    assert s2["table"] == {"done": 3, "failed": 0, "refused": 2}
    assert len((res / "rows.jsonl").read_text().splitlines()) == 5

    # A moved file is the same recording; --force redoes it, still one row.
    moved = tmp_path / "lab2-moved.csv"
    shutil.copy(arch / "site-b" / "lab2.csv", moved)
    shutil.copy(arch / "site-b" / "lab2.yaml", moved.with_suffix(".yaml"))
    assert main(["batch", "analyze", str(moved), "--out", str(res), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["skipped"] == 1
    assert main(["batch", "analyze", str(moved), "--out", str(res), "--workers", "1",
                 "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["done"] == 1
    t = _table(res)
    assert len(t) == 5 and "lab2-moved.csv" in t and "lab2.csv" not in t


@pytest.mark.slow
def test_recordings_sent_as_bytes_are_named_as_the_user_gave_them(tmp_path: Path, capsys):
    """With --transfer bytes (a cluster that shares no file system) the worker reads a
    copy; the errors still name the user's files."""
    arch = _archive(tmp_path / "archive")
    res = tmp_path / "results"
    assert main(["batch", "analyze", str(arch / "site-b" / "bad-sidecar.csv"),
                 str(arch / "site-a" / "cut.mcap"), "--out", str(res), "--workers", "1",
                 "--transfer", "bytes", "--json"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["transfer"] == "bytes" and s["refused"] == 2
    t = _table(res)
    assert str(arch / "site-b" / "bad-sidecar.yaml") in t["bad-sidecar.csv"]["error"]
    assert str(arch / "site-a" / "cut.mcap") in t["cut.mcap"]["error"]
    assert "ergorig-batch-" not in t["cut.mcap"]["error"]


def test_a_journal_cut_by_a_kill_loses_only_its_last_line(tmp_path: Path):
    r = Results(tmp_path / "res")
    base = {"source": "/a.mcap", "kind": "discover", "options": "{}", "status": "done"}
    r.add(base | {"content_hash": "aa"}, {"effects": []})
    r.add(base | {"content_hash": "bb", "status": "failed", "error": "x"}, None)
    with open(r.journal, "a") as fh:
        fh.write('{"source": "/c.mcap", "content_ha')          # SIGKILL mid-line
    again = Results(tmp_path / "res")
    assert [k.split(":")[0] for k in again.rows] == ["aa", "bb"]
    assert again.settled("aa:discover:{}") and not again.settled("bb:discover:{}")
    again.flush()
    assert pq.read_table(again.parquet).num_rows == 2
    # A damaged line anywhere else is refused, naming the file and line.
    lines = r.journal.read_text().splitlines()
    r.journal.write_text("\n".join([lines[0], "garbage", lines[1]]) + "\n")
    from contract.errors import InputDataError

    with pytest.raises(InputDataError, match=r"rows.jsonl: line 2"):
        Results(tmp_path / "res")


def test_batch_refuses_bad_arguments_before_any_work(tmp_path: Path, capsys, free_port):
    assert main(["batch", "discover", str(tmp_path / "none"), "--out",
                 str(tmp_path / "r"), "--json"]) == 2
    assert "no such file or folder" in json.loads(capsys.readouterr().out)["error"]
    (tmp_path / "empty").mkdir()
    assert main(["batch", "discover", str(tmp_path / "empty"), "--out",
                 str(tmp_path / "r"), "--json"]) == 2
    assert "no .mcap or .csv" in json.loads(capsys.readouterr().out)["error"]
    assert main(["batch", "discover", str(tmp_path / "empty"), "--out", str(tmp_path / "r"),
                 "--scheduler", "localhost:8786", "--json"]) == 2
    assert "tcp://HOST:8786" in json.loads(capsys.readouterr().out)["error"]
    (tmp_path / "x.mcap").write_bytes(b"x")
    assert main(["batch", "discover", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "x.mcap"),
                 "--json"]) == 2
    assert "not a directory" in json.loads(capsys.readouterr().out)["error"]
    # No scheduler there: exit 3, as for any network failure; nothing was recorded.
    assert main(["batch", "discover", str(tmp_path / "x.mcap"), "--out", str(tmp_path / "r"),
                 "--scheduler", f"tcp://127.0.0.1:{free_port}", "--json"]) == 3
    assert "could not reach a Dask scheduler" in json.loads(capsys.readouterr().out)["error"]
    assert not (tmp_path / "r" / "rows.jsonl").exists()


def _until(check, what: str, procs=()):
    """Readiness: poll ``check()`` until it is true (the test's timeout bounds the
    wait); a process that ended meanwhile fails the test with its log."""
    import time

    while not (got := check()):
        for p, log in procs:
            assert p.poll() is None, f"{what}: {log.name} ended: {log.read_text()[-2000:]}"
        time.sleep(0.1)
    return got


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(1500)
def test_discover_on_a_cluster_survives_a_lost_worker(tmp_path: Path, capsys):
    """Done-when of issue #44: a real `dask scheduler` and two `dask worker` processes
    on 127.0.0.1; `ergorig batch discover` on eight recordings (four good ones; a cut
    file, one that is no MCAP, a refused sidecar and a CSV without one); a worker
    killed while it runs one; the table still has one row each with the right statuses
    and the effects of the good ones; the same command again does no work."""
    import os
    import signal
    import sys

    from distributed import Client

    from tests.helpers import Processes

    arch = tmp_path / "archive"
    arch.mkdir()
    truth = {}
    for i, (K, rpm) in enumerate([(2500, 60), (3000, 70), (3500, 60), (4000, 70)]):
        record(arch / f"lab{i}.csv", I_Eff=60.0, K=K, C=2.0, rpm=rpm, seconds=25, seed=i)
        truth[f"lab{i}.csv"] = K
    (arch / "cut.mcap").write_bytes(FIXTURE.read_bytes()[:4096])
    (arch / "junk.mcap").write_bytes(b"not a recording\n" * 64)
    shutil.copy(arch / "lab0.csv", arch / "bad-sidecar.csv")
    shutil.copy(arch / "lab1.csv", arch / "no-sidecar.csv")
    (arch / "bad-sidecar.yaml").write_text("sample_rate_hz: 1000\nmodel: {kind: rigid, "
                                           "I_Eff: -5, T_Eff: 18}\n")
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = tmp_path / "scheduler.json"
    res = tmp_path / "results"
    with Processes(tmp_path) as procs:
        slog = tmp_path / "scheduler.log"
        s = procs.start([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                         "--no-dashboard", "--scheduler-file", str(sched_file)], log=slog)

        def scheduler_up():
            try:
                return json.loads(sched_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                return None

        addr = _until(scheduler_up, "the scheduler", [(s, slog)])
        workers = []
        for n in range(2):
            log = tmp_path / f"worker{n}.log"
            w = procs.start([dask, "worker", addr, "--nthreads", "1", "--no-nanny",
                             "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{n}"],
                            log=log)
            workers.append((w, log))
        with Client(addr, timeout="30s") as watch:
            watch.wait_for_workers(2)
            batch = procs.start([sys.executable, "-m", "ergorig.main", "batch", "discover",
                                 str(arch), "--out", str(res), "--scheduler", addr,
                                 "--json"], log=tmp_path / "batch.log")
            victim = workers[0][0]

            def busy():
                info = watch.scheduler_info(n_workers=-1)["workers"]
                a = next((a for a, w in info.items() if w.get("name") == "w0"), None)
                return a is not None and bool(watch.processing(workers=[a]).get(a))

            # Readiness: the victim holds a recording's task; then it is lost.
            _until(busy, "a task on the first worker", [(s, slog), (batch, tmp_path / "batch.log")])
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait()
            assert batch.wait() == 1, (tmp_path / "batch.log").read_text()[-3000:]
        text = (tmp_path / "batch.log").read_text()
        summary = json.loads(text[text.index("{\n"):])        # --json: the summary
        assert (summary["recordings"], summary["done"], summary["refused"],
                summary["failed"]) == (8, 4, 4, 0), summary
        t = _table(res)
        assert len(t) == 8
        assert {n: r["status"] for n, r in t.items() if r["status"] != "done"} == {
            "cut.mcap": "refused", "junk.mcap": "refused", "bad-sidecar.csv": "refused",
            "no-sidecar.csv": "refused"}
        # Each good row carries its discovery's answer: every one named is the
        # compliance the independent simulator has, at its stiffness; where none is
        # named (discovery is careful on 25 s of an unseen rider) nothing is explained.
        named = 0
        for name, K in truth.items():
            row = t[name]
            full = json.loads(Path(row["json_path"]).read_text())
            assert row["effects"] == "+".join(e["name"] for e in full["effects"])
            assert row["residual_explained"] == full["residual_explained"]
            if row["effects"]:
                assert row["effects"] == "drivetrain_compliance", row
                fitted = json.loads(row["effect_params"])["drivetrain_compliance"]["K_Eff"]
                assert fitted == pytest.approx(K, rel=0.15), name
                named += 1
            else:
                assert not row["residual_explained"], row
        assert named >= 2, {n: r["effects"] for n, r in t.items()}
        # Every good recording ended on the survivor or before the kill: one row each.
        assert sorted(json.loads(line)["source"] for line in
                      (res / "rows.jsonl").read_text().splitlines()) == sorted(
                          r["source"] for r in t.values())
        # The same command again does no work.
        assert main(["batch", "discover", str(arch), "--out", str(res), "--scheduler", addr,
                     "--json"]) == 1
        again = json.loads(capsys.readouterr().out)
        assert (again["skipped"], again["done"], again["refused"], again["failed"]) == \
            (8, 0, 0, 0)


def test_a_study_trial_is_judged_by_what_it_raised(tmp_path: Path):
    """A trial's refusal is the analysis's own (InputDataError: refused, naming the
    file), as for analyze and discover, not a guess from its message's words."""
    from batch.tasks import Job, run_job

    bad = tmp_path / "t01.mcap"
    bad.write_bytes(b"junk")
    row = run_job(Job(str(bad), "0" * 64, "trial", {}))["row"]
    assert row["status"] == "refused" and str(bad) in row["error"], row
