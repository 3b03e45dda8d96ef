"""deploy/certs/make_certs.sh makes a CA and role certificates that zenoh's TLS (rustls) accepts:
v3, SANs as requested, CN = role, EKU server+client auth, chain verifies, private keys 0600."""

from __future__ import annotations

import shutil
import stat
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "deploy" / "certs" / "make_certs.sh"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl missing")


def text(cert: Path) -> str:
    return subprocess.run(["openssl", "x509", "-in", str(cert), "-noout", "-text"], capture_output=True,
                          text=True, check=True).stdout


def test_makes_ca_and_role_certificates(tmp_path):
    out = tmp_path / "certs"
    subprocess.run(["bash", str(SCRIPT), "-o", str(out), "-s", "aerial=DNS:aerial.local,IP:10.0.0.2"],
                   check=True, capture_output=True)
    assert {p.name for p in out.iterdir()} == {f"{n}.{e}" for n in ("ca", "master", "aerial", "router")
                                              for e in ("crt", "key")}
    ca = text(out / "ca.crt")
    assert "CA:TRUE" in ca and "Certificate Sign" in ca
    for role in ("master", "aerial", "router"):
        t = text(out / f"{role}.crt")
        assert f"CN = {role}" in t and "Version: 3" in t and "CA:FALSE" in t
        assert "TLS Web Server Authentication" in t and "TLS Web Client Authentication" in t
        subprocess.run(["openssl", "verify", "-CAfile", str(out / "ca.crt"), str(out / f"{role}.crt")],
                       check=True, capture_output=True)
        assert stat.S_IMODE((out / f"{role}.key").stat().st_mode) == 0o600
        assert (out / f"{role}.key").read_text().startswith("-----BEGIN PRIVATE KEY-----")  # PKCS#8
    assert "DNS:aerial.local, IP Address:10.0.0.2" in text(out / "aerial.crt")
    assert "DNS:master" in text(out / "master.crt")


def test_reuses_the_ca_to_add_a_station_and_rejects_bad_arguments(tmp_path):
    subprocess.run(["bash", str(SCRIPT), "-o", str(tmp_path), "-r", "master"], check=True,
                   capture_output=True)
    ca_before = (tmp_path / "ca.crt").read_bytes()
    subprocess.run(["bash", str(SCRIPT), "-o", str(tmp_path), "-r", "aerial"], check=True,
                   capture_output=True)
    assert (tmp_path / "ca.crt").read_bytes() == ca_before
    bad = subprocess.run(["bash", str(SCRIPT), "-o", str(tmp_path), "-s", "pilot=DNS:x"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "unknown role" in bad.stderr
