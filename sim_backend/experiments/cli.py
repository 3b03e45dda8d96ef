"""``teleop scenario list | run NAME [--out DIR] [--seed N] [--set k=v] [--short] | run --all | report``.

``run`` writes ``<out>/<name>/metrics.json`` and the PNG figures (default out: ``scenario_runs``, and
``scenario_runs/short`` with ``--short``),
prints a one-screen summary and exits 1 if a claim failed. ``report`` runs nothing: it reads the
``metrics.json`` files under ``--runs`` and writes ``docs/results.md`` with the claims table and
the figures (copied to ``docs/figures/``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sim_backend.experiments import registry

DEFAULT_OUT = Path("scenario_runs")


def _cmd_list(args: argparse.Namespace) -> int:
    for n in registry.names():
        s = registry.get(n)
        print(f"{n:<22} {s.paper:<16} {s.title}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from sim_backend.experiments.runner import run_experiment, summary

    if args.all == bool(args.name):
        print("teleop scenario run: give a NAME or --all")
        return 2
    todo = registry.names() if args.all else [args.name]
    out = Path(args.out) / "short" if args.short and args.out == str(DEFAULT_OUT) else Path(args.out)
    ok = True
    for n in todo:
        spec = registry.get(n)
        res = run_experiment(spec, short=args.short, seed=args.seed, overrides=tuple(args.overrides),
                             out_dir=out / n)
        print(summary(res), flush=True)
        ok = ok and res.passed
    return 0 if ok else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from sim_backend.experiments.report import write_report

    path = write_report(Path(args.runs), Path(args.output), Path(args.figures))
    print(f"wrote {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``teleop scenario ...`` (entry point ``omniteleop.commands``)."""
    p = subparsers.add_parser("scenario", help="the paper's experiments as reproducible scenarios")
    sub = p.add_subparsers(dest="scenario_command")
    ls = sub.add_parser("list", help="list the scenarios")
    ls.set_defaults(func=_cmd_list)
    r = sub.add_parser("run", help="run a scenario (or --all), write metrics.json + figures")
    r.add_argument("name", nargs="?", choices=registry.names(), help="scenario name")
    r.add_argument("--all", action="store_true", help="run every scenario")
    r.add_argument("--out", default=str(DEFAULT_OUT), help="output directory (one sub-directory per scenario)")
    r.add_argument("--seed", type=int, default=None, help="replace the scenario's sim seed and the network seed")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="aerial.<key>=, master.<key>=, sim.<key>= or world.<key>= override (repeatable)")
    r.add_argument("--short", action="store_true", help="the short (CI) version")
    r.set_defaults(func=_cmd_run)
    rep = sub.add_parser("report", help="write docs/results.md from the runs' metrics.json")
    rep.add_argument("--runs", default=str(DEFAULT_OUT), help="directory holding <scenario>/metrics.json")
    rep.add_argument("--output", default="docs/results.md", help="markdown file to write")
    rep.add_argument("--figures", default="docs/figures", help="where the report's figures are copied")
    rep.set_defaults(func=_cmd_report)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    return p
