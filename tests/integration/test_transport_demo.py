"""`teleop demo` (for now a loopback ping between two subprocesses) runs and exits cleanly."""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration


def test_demo_runs_two_processes_and_exits_cleanly():
    res = subprocess.run([sys.executable, "-m", "teleop.cli", "demo", "--duration", "1"], capture_output=True,
                         text=True, timeout=90)
    assert res.returncode == 0, res.stderr
    assert "[client] rtt" in res.stdout and "[server]" in res.stdout
