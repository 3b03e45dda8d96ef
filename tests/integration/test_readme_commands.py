"""The README's main-job command, verbatim, in a fresh copy of the tree with a fresh venv.

(.ci/run executes the README's test command; this checks the other one: install + ``teleop demo``.)
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.integration, pytest.mark.slow]


def readme_command(marker: str) -> str:
    lines = (ROOT / "README.md").read_text().splitlines()
    return lines[lines.index(f"# {marker}") + 1]


def test_ci_runs_the_readme_test_command():
    assert "test-command" in (ROOT / ".ci" / "run").read_text()
    assert "pytest" in readme_command("test-command")


@pytest.mark.timeout(900)
def test_main_command_runs_from_a_fresh_venv(tmp_path):
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    copy = tmp_path / "omniteleop"
    for f in files:
        src = ROOT / f
        if src.is_file():
            (copy / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, copy / f)
    cmd = readme_command("main-command")
    r = subprocess.run(["bash", "-c", cmd], cwd=copy, capture_output=True, text=True, timeout=840)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "teleop demo: summary" in r.stdout
    summaries = list((copy / "teleop-out").glob("demo-*/summary.json"))
    assert len(summaries) == 1
    s = json.loads(summaries[0].read_text())
    assert s["exit_codes"] == {"master": 0, "aerial": 0}
    assert s["thrust_limit_respected"]
    assert "ENGAGED" in s["aerial_state_sequence"]
