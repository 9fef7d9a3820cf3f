"""Control over TLS with mutual authentication, end to end (#17 item 11).

Certificates are made in the test with openssl, by the recipe in
deploy/zenoh/README.md (loopback names included): the daemon's control
session takes an operator certificate, refuses a reader certificate (the
ACL: no reply), and refuses a certificate from a foreign CA (no session).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from daq.control_api import TlsFiles, request
from ergorig.main import main
from tests.helpers import admitted_again, wait_port

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def _ca(d: Path, name: str) -> tuple[Path, Path]:
    key, cert = d / f"{name}-key.pem", d / f"{name}.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                    "-subj", f"/CN={name}", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True)
    return cert, key


def _cert(d: Path, cn: str, ca: tuple[Path, Path], tag: str = "") -> tuple[Path, Path]:
    """As the README: a key, a request, and a certificate the CA signs, whose names
    include the loopback ones so that tls/127.0.0.1 and tls/localhost verify."""
    key, csr, cert = d / f"{cn}{tag}-key.pem", d / f"{cn}{tag}.csr", d / f"{cn}{tag}-cert.pem"
    ext = d / f"{cn}{tag}.ext"
    ext.write_text(f"subjectAltName=DNS:{cn},DNS:localhost,IP:127.0.0.1\n")
    subprocess.run(["openssl", "req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={cn}",
                    "-keyout", str(key), "-out", str(csr)], check=True, capture_output=True)
    subprocess.run(["openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey",
                    str(ca[1]), "-CAcreateserial", "-days", "2", "-out", str(cert),
                    "-extfile", str(ext)], check=True, capture_output=True)
    return cert, key


@pytest.mark.timeout(180)
def test_mtls_operator_accepted_reader_and_foreign_ca_refused(tmp_path: Path, free_port: int,
                                                              capsys):
    import socket

    from rig.virtual import run_virtual_rig

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        cport = int(s.getsockname()[1])
    lab = _ca(tmp_path, "lab-ca")
    foreign = _ca(tmp_path, "other-ca")
    rig = _cert(tmp_path, "rig-virtual", lab)
    op = _cert(tmp_path, "operator-1", lab)
    reader = _cert(tmp_path, "dashboard-1", lab)
    impostor = _cert(tmp_path, "operator-1", foreign, tag="-foreign")
    ke = "ergorig/virtual/control/**"
    conf = tmp_path / "control-tls.json5"
    conf.write_text(json.dumps({
        "mode": "peer", "listen": {"endpoints": [f"tls/127.0.0.1:{cport}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(lab[0]), "listen_certificate": str(rig[0]),
            "listen_private_key": str(rig[1]), "enable_mtls": True}}},
        "access_control": {
            "enabled": True, "default_permission": "deny",
            "rules": [
                {"id": "q", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
                 "key_exprs": [ke]},
                {"id": "r", "permission": "allow", "flows": ["egress"], "messages": ["reply"],
                 "key_exprs": [ke]},
                {"id": "adv", "permission": "allow", "flows": ["egress"],
                 "messages": ["declare_queryable"], "key_exprs": [ke]}],
            "subjects": [{"id": "operators", "cert_common_names": ["operator-1"]},
                         {"id": "anyone"}],
            "policies": [{"rules": ["q", "r"], "subjects": ["operators"]},
                         {"rules": ["adv"], "subjects": ["anyone"]}]}}))
    result: dict = {}
    box: dict = {}
    th = threading.Thread(target=lambda: result.update(run_virtual_rig(
        120.0, tmp_path, zenoh_listen=[f"tcp/127.0.0.1:{free_port}"],
        started=lambda daemon, stop: box.update(stop=stop),
        overrides={"control": {"enabled": True, "frame_timeout_s": 3.0},
                   "control_api": {"enabled": True, "config_file": str(conf)}})))
    th.start()
    ops = TlsFiles(str(lab[0]), str(op[0]), str(op[1]))
    try:
        wait_port(cport, th.is_alive)
        for ep in (f"tls/127.0.0.1:{cport}", f"tls/localhost:{cport}"):
            while True:          # readiness: the control queryable answers
                ok = request(ep, "virtual", "setpoint", {"T_Eff_Nm": 15.0}, None, None, tls=ops)
                if ok.get("refused_by") != "acl":
                    break
            assert ok["accepted"] is True, ok
        r = request(f"tls/127.0.0.1:{cport}", "virtual", "setpoint", {"T_Eff_Nm": 16.0}, None,
                    None, tls=TlsFiles(str(lab[0]), str(reader[0]), str(reader[1])))
        assert r["accepted"] is False and r["refused_by"] == "acl", r
        r = request(f"tls/127.0.0.1:{cport}", "virtual", "setpoint", {"T_Eff_Nm": 17.0}, None,
                    None, tls=TlsFiles(str(lab[0]), str(impostor[0]), str(impostor[1])))
        assert r["accepted"] is False and r["refused_by"] == "auth", r
        # The CLI, as an operator would use it (once the impostor's backoff has passed).
        admitted_again(lambda: request(f"tls/127.0.0.1:{cport}", "virtual", "mark", {}, None,
                                         None, tls=ops))
        assert main(["control", "mark", "tls ok", "--rig", "virtual", "--control",
                     f"tls/localhost:{cport}", "--tls-ca", str(lab[0]), "--tls-cert",
                     str(op[0]), "--tls-key", str(op[1]), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["accepted"] is True
        # From other processes, as another program on the lab network would try.
        for cert, why in ((reader, "acl"), (impostor, "auth")):
            admitted_again(lambda: request(f"tls/127.0.0.1:{cport}", "virtual", "mark", {},
                                             None, None, tls=ops))
            p = subprocess.run([sys.executable, "-m", "ergorig.main", "control", "setpoint",
                                "19", "--rig", "virtual", "--control", f"tls/localhost:{cport}",
                                "--tls-ca", str(lab[0]), "--tls-cert", str(cert[0]),
                                "--tls-key", str(cert[1]), "--json"],
                               capture_output=True, text=True)
            assert p.returncode == 3 and json.loads(p.stdout)["refused_by"] == why, p
        assert main(["control", "mark", "x", "--rig", "virtual", "--control",
                     f"tcp/127.0.0.1:{cport}", "--tls-ca", str(lab[0]), "--json"]) == 2
        assert "tls/ endpoint" in json.loads(capsys.readouterr().out)["error"]
    finally:
        while th.is_alive() and "stop" not in box:
            th.join(0.05)
        if "stop" in box:
            box["stop"].set()
        th.join()
    assert result.get("exit_code") == 0
