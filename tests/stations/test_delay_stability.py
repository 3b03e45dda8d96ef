"""Bilateral stability under delay, in lockstep (both stations' real code, both simulators, the
LoopbackNetwork delaying each direction by the same one-way delay, no jitter: RTT = 2 x delay).

Setup: `push_short` with a light grip (hand 200 N/m, 2 N s/m): engage, fly the tool to the wall 1 m
ahead, lean on it from ~4 s, disengage at 7.5 s. Figures over the contact phase 4-7 s, contact force
from the simulator's truth (`sim/truth` world contact force), observed energy from the master's
passivity observer (master_station/passivity.py; it runs in every run, the damper only where stated).

Why the default loop does not go unstable at RTT 200 ms: pressing on the wall, the feedback acts on
the admittance like a delayed spring of K1 m / T_h x K_M = 0.02 x 3.2 / 0.005 x 5 = 64 N/m, small
against the damping the handle already has (admittance 12.6 N s/m + hand): no frequency where the
delayed loop gain reaches one. A 15x feedback gain (a "crisper" wall, `feedback.gain = 15`, clamp
raised to 40 N) crosses that margin: at RTT 200 ms the handle and the vehicle oscillate against the
wall and the port generates energy. The passivity controller removes it.

Measured (8 s runs; RTT 0 / 200 ms): nominal gain: max contact 11.6 / 11.6 N, E_min -0.04 J at both;
15x gain: max contact 11.6 / 20.8 N, contact std 1.1 / 3.7 N, E_min -0.16 / -2.37 J; 15x gain with
the controller at RTT 200 ms: max contact 11.6 N, std 1.1 N, E_min -0.05 J (the damper is capped at
0.5 M_t/dt, so a deficit made within one step by a large wrench is not always cancelled in that step).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.lockstep import build_lockstep
from sim_backend.plugin import load_operator_profile

HIGH_GAIN = ("core.feedback.gain=15", "core.feedback.force_max=40")
CONTACT = (4.0, 7.0)  # [s] leaning on the wall
EPS_J = 0.1  # energy tolerance for "passive" [J]: the kinetic energy of the 1 kg admittance at 0.45 m/s


def _run(delay_s: float, overrides: tuple[str, ...] = (), pc: bool = False) -> dict[str, float]:
    prof = load_operator_profile("push_short")
    prof["hand"]["damping_t"] = 2.0
    ls = build_lockstep("push_and_slide", prof, delay_s=delay_s,
                        master_overrides=overrides + (f"station.passivity.enabled={str(pc).lower()}",))
    ls.run(8.0)
    tt = ls.log.t("sim/truth")
    fc = np.linalg.norm([d["world"]["contact_force_world"] for _, d in ls.log.channels["sim/truth"]], axis=1)
    window = (tt > CONTACT[0]) & (tt < CONTACT[1])
    E = ls.log.array("master/signals", "passivity_energy")
    th = ls.log.array("aerial/signals", "thrust")
    return {"contact_max": float(fc.max()), "contact_std": float(fc[window].std()),
            "contact_mean": float(fc[window].mean()), "E_min": float(E[:, 0].min()), "thrust_max": float(np.nanmax(th))}


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, float]]:
    out = {
        "nominal_0": _run(0.0), "nominal_100": _run(0.1),
        "high_0": _run(0.0, HIGH_GAIN), "high_100": _run(0.1, HIGH_GAIN), "high_100_pc": _run(0.1, HIGH_GAIN, pc=True),
    }
    for name, r in out.items():
        print(name, {k: round(v, 3) for k, v in r.items()})
    return out


def test_nominal_gains_stay_stable_at_200_ms_rtt(runs):
    r0, r = runs["nominal_0"], runs["nominal_100"]
    assert r0["contact_mean"] > 2.0  # really leaning on the wall
    assert r["contact_max"] <= 1.05 * r0["contact_max"]
    assert r["contact_std"] <= 1.5 * r0["contact_std"] + 0.2
    assert r["E_min"] >= -EPS_J


def test_high_feedback_gain_goes_unstable_at_200_ms_rtt_without_the_controller(runs):
    r0, r = runs["high_0"], runs["high_100"]
    assert r0["contact_max"] <= 1.05 * runs["nominal_0"]["contact_max"]  # fine without delay
    assert r["contact_max"] >= 1.5 * r0["contact_max"]  # oscillating against the wall
    assert r["contact_std"] >= 2.5 * r0["contact_std"]
    assert r["E_min"] <= -1.0  # the port generated over a joule: active


def test_passivity_controller_keeps_the_port_passive_and_the_contact_bounded(runs):
    r0, r = runs["high_0"], runs["high_100_pc"]
    assert r["E_min"] >= -EPS_J
    assert r["contact_max"] <= 1.1 * r0["contact_max"]
    assert r["contact_std"] <= 1.5 * r0["contact_std"] + 0.2
    assert r["contact_mean"] > 2.0  # still pushing on the wall: the damper did not just decouple
    assert r["thrust_max"] <= 10.0
