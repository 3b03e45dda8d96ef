"""deploy/systemd units: `systemd-analyze verify` is silent, the security exposure stays low, and the
units say what the safety design needs (notify + watchdog, restart into a disengaged start, hardening).

`systemd-analyze verify` exits 0 even on unknown keys, so the test requires empty output. It also
checks that ExecStart's binary exists; the units point at the production venv
(/opt/omniteleop/venv/bin/...), so the test verifies a copy whose ExecStart points at this venv's
console scripts (same names, installed by `pip install -e .`).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD_DIR = Path(__file__).resolve().parents[2] / "deploy" / "systemd"
UNITS = ["teleop-aerial.service", "teleop-master.service", "teleop-router.service"]
PROD_BIN = "/opt/omniteleop/venv/bin/"
EXPOSURE_MAX = 2.5  # systemd rates < 2 "OK"; ours measure 1.4 (router) and 1.7 (stations)

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")


def keys(unit: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in (SYSTEMD_DIR / unit).read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def local_copy(unit: str, tmp_path: Path, extra: str = "") -> Path:
    bindir = Path(sys.executable).parent
    text = (SYSTEMD_DIR / unit).read_text().replace(PROD_BIN, f"{bindir}/")
    exe = re.search(r"^ExecStart=(\S+)", text, re.M).group(1)
    assert Path(exe).exists(), f"{exe} missing: install the project (pip install -e .) into this venv"
    path = tmp_path / unit
    path.write_text(text.replace("[Install]", f"{extra}\n[Install]") if extra else text)
    return path


def analyze(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", *args], capture_output=True, text=True, timeout=60)


@needs_analyze
@pytest.mark.parametrize("unit", UNITS)
def test_verify_is_silent(unit, tmp_path):
    proc = analyze("verify", str(local_copy(unit, tmp_path)))
    assert proc.returncode == 0
    assert proc.stdout + proc.stderr == ""


@needs_analyze
def test_verify_output_catches_a_bad_key(tmp_path):
    # the empty-output criterion is meaningful: an unknown key is reported (while rc stays 0)
    proc = analyze("verify", str(local_copy(UNITS[0], tmp_path, extra="[Service]\nWatchdogSecs=1")))
    assert "WatchdogSecs" in proc.stdout + proc.stderr


@needs_analyze
@pytest.mark.parametrize("unit", UNITS)
def test_security_exposure_is_low(unit, tmp_path):
    proc = analyze("security", "--offline=yes", "--no-pager", str(local_copy(unit, tmp_path)))
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", proc.stdout)
    assert match, proc.stdout[-500:] + proc.stderr
    assert float(match.group(1)) <= EXPOSURE_MAX


@pytest.mark.parametrize("unit", UNITS)
def test_unit_is_notify_with_watchdog_restart_and_hardening(unit):
    k = keys(unit)
    assert k["Type"] == ["notify"] and k["NotifyAccess"] == ["main"]
    assert k["WatchdogSec"] and k["Restart"] == ["on-failure"]
    assert k["NoNewPrivileges"] == ["yes"] and k["CapabilityBoundingSet"] == [""]
    assert k["ProtectSystem"] == ["strict"] and k["PrivateTmp"] == ["yes"]
    assert "AF_PACKET" not in k["RestrictAddressFamilies"][0]
    assert k["User"] == ["omniteleop"]


@pytest.mark.parametrize("unit", UNITS)
def test_every_execstart_variable_is_in_the_example_env_file(unit):
    k = keys(unit)
    env_file = SYSTEMD_DIR / (unit.removesuffix(".service") + ".env")
    defined = {line.split("=", 1)[0] for line in env_file.read_text().splitlines()
               if "=" in line and not line.startswith("#")}
    used = set(re.findall(r"\$\{(\w+)\}", k["ExecStart"][0]))
    assert used and used <= defined, used - defined
    assert k["EnvironmentFile"][0].startswith("/etc/omniteleop/")


def test_cli_and_realtime_per_unit():
    aerial, master, router = (keys(u) for u in UNITS)
    assert aerial["ExecStart"][0].split()[0].endswith("/teleop-aerial")
    for flag in ("--vehicle-id", "--backend", "--config", "--zenoh"):
        assert flag in aerial["ExecStart"][0]
    for flag in ("--vehicle-id", "--device", "--config", "--zenoh"):
        assert flag in master["ExecStart"][0]
    assert router["ExecStart"][0].split()[1:3] == ["router", "--config"]
    assert aerial["LimitRTPRIO"] == master["LimitRTPRIO"] == ["50"]
    assert "RestrictRealtime" not in aerial and router["RestrictRealtime"] == ["yes"]


@pytest.mark.parametrize("unit", ["teleop-aerial.service", "teleop-master.service"])
def test_station_kernel_cache_is_writable_and_jit_allowed(unit):
    """ProtectSystem=strict makes the package read-only: numba's cache must point into the unit's own
    CacheDirectory, and MemoryDenyWriteExecute (which forbids any JIT) must stay off."""
    k = keys(unit)
    env = dict(e.split("=", 1) for e in k.get("Environment", []))
    assert k["CacheDirectory"] == ["omniteleop"]
    assert env["NUMBA_CACHE_DIR"].startswith("/var/cache/omniteleop/")
    assert k.get("MemoryDenyWriteExecute", ["no"]) == ["no"]
