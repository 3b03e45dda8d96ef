"""The umbrella CLI: subcommands, plugin discovery, no upward imports."""

import subprocess
import sys

import pytest

from teleop import cli


def test_core_subcommands_exist():
    ap = cli.build_parser()
    sub = next(a for a in ap._actions if a.dest == "command")
    assert {"router", "ping", "demo"} <= set(sub.choices)


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0 and "omniteleop" in capsys.readouterr().out


class FakeEP:
    def __init__(self, name, fn):
        self.name, self.value, self._fn = name, f"fake:{name}", fn

    def load(self):
        if isinstance(self._fn, Exception):
            raise self._fn
        return self._fn


def test_plugins_register_subcommands_and_broken_ones_do_not_break_the_cli(monkeypatch, capsys):
    def register(subparsers):
        p = subparsers.add_parser("hello", help="plugin command")
        p.add_argument("--who", default="world")
        p.set_defaults(func=lambda args: print(f"hello {args.who}") or 0)

    eps = [FakeEP("hello", register), FakeEP("broken", ImportError("no such module"))]
    monkeypatch.setattr(cli, "entry_points", lambda group: eps if group == cli.ENTRY_POINT_GROUP else [])
    assert cli.main(["hello", "--who", "pilot"]) == 0
    out, err = capsys.readouterr()
    assert "hello pilot" in out and "broken" in err and "failed to load" in err


def test_bad_zenoh_config_is_a_clean_error(tmp_path, capsys):
    assert cli.main(["router", "--zenoh-config", str(tmp_path / "nope.json5"), "--duration", "0"]) == 2
    assert "cannot load zenoh config" in capsys.readouterr().err


def test_cli_imports_no_station_or_sim_code():
    code = (
        "import sys, teleop.cli\n"
        "up = ('aerial_station', 'master_station', 'sim_backend')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in up]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
