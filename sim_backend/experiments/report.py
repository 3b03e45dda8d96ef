"""``teleop scenario report``: docs/results.md from the runs' metrics.json (nothing is re-run).

Reads ``<runs>/<name>/metrics.json`` (full runs, ``teleop scenario run --all``) and
``<runs>/short/<name>/metrics.json`` (``--short``); the claims table shows both where present. The
figures of the full run (else the short one) are copied to ``<figures>/`` and linked.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from sim_backend.experiments import registry
from sim_backend.experiments.runner import fmt

FINDINGS = """## Findings: what is not reproduced, and why

* **Engage transient (free_flight, all scenarios).** `AerialCore.reset()` (called on every engage)
  zeroes the controller's robust integrals. With the free-flight mismatch (mass +4 %, thrust -3 %) the
  vehicle then sags ~4 cm below the re-anchored pose for ~1.5 s, beyond e_p^M, and the proposed
  feedback renders ~0.6 N downwards (`filter_engage_transient_*`). The claim is therefore stated over
  the steady hover window (engage + 4 s). Suggested fix (aerial core): re-anchor the desired pose on
  engage without zeroing the integrals, as the HOLD path already does. Checked by a monkeypatch
  (not committed): keeping `ctrl.nu` on re-anchor brings the short run's engage transient from
  0.63 N / 4.1 cm to 0 N / 1.8 cm.
* **Saturation ablation (V.F).** With the default anti-windup bound `controller.nu_p_max = 20 N` the
  push saturates at ~23 N of wall force: without the filter the commanded thrust exceeds T_max
  (10.6 N) but the vehicle does not destabilize (y/z error 1 cm). With `nu_p_max = 30 N` (full run)
  the unfiltered run destabilizes as in the paper, but the filtered run then fails too: the robust
  integral sits in w0 (the part of the wrench the filter cannot shape), keeps winding up against the
  wall, and the filter can only relieve the loaded rotors by driving the desired pose down and back
  (saturation feedback up to ~27 N, position excursion 0.86 m, attitude error 26 deg, commanded thrust
  still 10.4 N). Freezing the integral while the saturation filter is active (monkeypatch, not
  committed) does *not* fix it (y/z error 0.17 m, ||e_R|| 43 deg): the filter's acceleration-level
  relief (desired pose driven down and back) fights the interaction filter and the position loop; this
  needs the aerial core's owners. The loaded rotors are T2 and T5 (the arms at +-90 deg, across the push)
  rather than the paper's #3/#4 (different numbering/arm layout).
* **Thrust limit at 97 % load (pick_and_place).** The saturation filter's discrete guard keeps the
  commanded ||T_i|| within ~1-2.5 % of T_max but not strictly below it at the edge of the thrust
  budget: 10.25 N for ~50 ms when the box is hooked at 61.5 deg, ~10.02 N while decelerating the
  descent; 60 ms above T_max in total, the applied thrust is clipped. The paper keeps a safety margin
  below the hard bound for the same reason (Sec. V.F); the saturation filter has no margin parameter
  yet (suggested: `saturation.T_margin`).
* **Pick geometry.** The stock world needs only ~44 deg; `pick_and_place_steep` moves the back obstacle
  so >= 57.5 deg is required, and the thrust budget (3 % mismatch) caps the pick at ~64 deg. While
  pitching back with the box the vehicle sags ~10 cm, a rear guard grazes the back obstacle's top
  (8 N) and the attitude error peaks at 12.6 deg (> the relaxed 10 deg soft bound).
* **DOB baseline magnitude.** With `dob.gain = 0.2` the baseline's drifting wrench (<= 0.28 N) keeps the
  free handle within 5 mm, inside the master's 1 cm deadband: the wrench drifts as in Fig. 5a, but unlike
  the paper the drift does not turn into commands that move the AM.
* **Plug.** `sim_backend.objects.Plug` unseats on |hook force| > break_force in any direction, so with
  the stiff 2000 N/m hook a 3 mm approach overshoot after the capture pushes the plug out; the plug
  scenario uses a 400 N/m strap hook (own world file). Suggested fix (sim): count only the pull out of
  the socket.
* **Yaw feedback is weak.** The attitude part of the feedback is K1 J dOmega / T_h ~ 0.01 N m at 8 deg of
  yaw error (x5 gains): its direction agrees (cos ~ 1) but it is far below the master's rotational
  deadband (0.05 rad x 1 N m/rad), so the handle does not visibly rotate.
* **Sustained loads fade from the feedback.** Under a steady interaction force (cart drag ~2.5 N) the
  proposed feedback renders while the tracking error exceeds its bound, then vanishes once the robust
  integral has absorbed the load (the error is back inside e_p^M): in cart_pull only part of the
  hooked, pulling samples carry feedback (`pull_rendered_fraction`: 16 % full, 36 % short); where it
  renders it points at the cart.
* **K1, K2 x5.** The paper raises the gains "in Section V.C", which is the feedback-validation
  experiment (external_pull); the tasks (V.D) use the V.A gains here.
"""


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def _md(text: str) -> str:
    """Escape table-breaking pipes (||T_i||, |e_p|) for a markdown cell."""
    return str(text).replace("|", "\\|")


def _cell(rec: dict[str, Any] | None, cid: str) -> str:
    if rec is None or cid not in rec["claims"]:
        return "—"
    c = rec["claims"][cid]
    return f"{fmt(c['measured'])} {'✅' if c['passed'] else '❌'}"


def write_report(runs: Path, output: Path, figures: Path) -> Path:
    output.parent.mkdir(parents=True, exist_ok=True)
    figures.mkdir(parents=True, exist_ok=True)
    rel_fig = Path(os.path.relpath(figures.resolve(), output.parent.resolve()))
    lines = ["# Results: the paper's experiments in simulation", "",
             "Generated by `teleop scenario report` from the `metrics.json` of `teleop scenario run --all` "
             "(full) and `teleop scenario run --all --short` (the CI versions, also asserted by "
             "`tests/scenarios/`). Every run is deterministic for its seed; re-run a single one with "
             "`teleop scenario run NAME [--short] [--seed N] [--set aerial.core.<key>=...]`. Regenerate: "
             "`teleop scenario run --all --out D && teleop scenario run --all --short --out D/short && "
             "teleop scenario report --runs D`.", "",
             "| scenario | claim | threshold | short | full |", "|---|---|---|---|---|"]
    sections: list[str] = []
    for name in registry.names():
        spec = registry.get(name)
        full, short = _load(runs / name / "metrics.json"), _load(runs / "short" / name / "metrics.json")
        if full is None and short is None:
            lines.append(f"| {name} | (not run) | | | |")
            continue
        ids = list(dict.fromkeys([*(short or {}).get("claims", {}), *(full or {}).get("claims", {})]))
        for cid in ids:
            c = (full or short)["claims"].get(cid) or short["claims"][cid]
            lines.append(f"| {name} | {_md(c['text'])} | {_md(c['op'])} {fmt(c['threshold'])} {_md(c['unit'])} | "
                         f"{_cell(short, cid)} | {_cell(full, cid)} |")
        rec = full or short
        sec = [f"## {name} — {spec.title} (paper {spec.paper})", "", spec.notes, "",
               f"World `{rec['world']}`, operator `{rec['operator']}`, {rec['duration_s']:.0f} s "
               f"({'full' if full else 'short'} run shown); variants: "
               + ", ".join(f"`{k}` ({v['label']})" for k, v in rec["variants"].items()) + ".", ""]
        src = runs / name if full else runs / "short" / name
        for fig in rec["figures"]:
            shutil.copy2(src / fig, figures / fig)
            sec += [f"![{fig}]({rel_fig / fig})", ""]
        sec += ["<details><summary>metrics</summary>", "", "```json",
                json.dumps(rec["metrics"], indent=1)[:6000], "```", "</details>", ""]
        sections += sec
    lines += ["", FINDINGS, *sections]
    output.write_text("\n".join(lines) + "\n")
    return output
