"""Both real station processes in two namespaces over the emulated link, one push-and-slide with haptic
feedback per cell: one-way delay 0/20/50/100 ms with +-25 % jitter x loss 0/1/5 %, plus 3 s cable cuts
(runner and figures: `teleop.netem.matrix`; the table: docs/network.md).

Every cell is a test and CI runs all 14 (about 4-5 minutes; `teleop netem-matrix` writes the same as a
table). OMNITELEOP_NETEM_QUICK=1 restricts a developer run to QUICK, the corners (~1 min): the clean link,
the middle (50 ms, 1 %), the worst corner (100 ms, 5 %) and the cut at 20 ms.

Host stalls: the stations are ordinary (nice -10, not real-time) processes and the emulator forwards
packets in a Python process; on a loaded 2-core machine one of them occasionally stalls for > 100 ms
(measured: master send gaps of 70-105 ms, forwarder delays of 190-460 ms). The aerial station then
HOLDs, correctly. Such a HOLD must be explained (the newest command was older than the 100 ms timeout
when it began); if it came before the tool reached the wall the cell says nothing about contact, so
`run_cell` runs it once more (column "run" in the table).

Facts per cell, tolerances stated (scheduling on a shared 2-core machine only adds latency):
- RTT p50 from our latency stamps (LatencyTracker on each station's recorded receive times and stamps)
  within [-(2 ms + 2.5 %), +(10 ms + 10 %)] of the emulator model's RTT median for this impairment
  (FIFO jitter included); the true one-way median (namespaces share CLOCK_MONOTONIC, so receive time
  minus send stamp is exact) within [-(1 ms + 2.5 %), +(6 ms + 10 %)] of the model's one-way median;
  the NTP-style one-way estimate within its own asymmetry bound (+ the same late allowance).
- No rotor thrust above T_max = 10 N.
- Engaged, the position error stays within e_p^M = 2.5 cm per axis in free flight and along the wall
  (tangential); along the wall normal the desired pose leads the blocked vehicle by <= 7 cm (the soft
  CBF lead, 6.0 cm on an ideal link); after a HOLD, |p - p_d| <= 2 e_p^M.
- The feedback stays bounded: finite, <= 8 N on the handle (the master clamp) and <= 3 N at the aerial
  station (1.1 N peak on an ideal link: delay and loss do not make it grow).
- Cut: the aerial station was ENGAGED (pressing on the wall) when the cable was pulled, HOLDs within the
  100 ms command timeout + one 5 ms period + 50 ms scheduling slack after the last command received,
  stays in HOLD after the restore while the operator still leans on the handle, leaves HOLD only to IDLE
  on the operator's disengage, and engages again on the operator's re-engage; the master's feedback is
  exactly zero from timeout + ramp (0.3 s) after the cut until the restore.
"""

from __future__ import annotations

import os

import pytest

from teleop.netem.matrix import FULL, QUICK, markdown, run_cell

pytestmark = [pytest.mark.integration]  # without root: the loopback UDP proxy (teleop.netem.loopback)
QUICK_ONLY = os.environ.get("OMNITELEOP_NETEM_QUICK") == "1"  # developer opt-out: the 4 corner cells only


def _param(cell):
    if cell in QUICK:
        return pytest.param(cell, id=cell.name)
    skip = pytest.mark.skipif(QUICK_ONLY, reason="OMNITELEOP_NETEM_QUICK=1: corner cells only (CI runs all)")
    return pytest.param(cell, id=cell.name, marks=[pytest.mark.slow, skip])


@pytest.mark.parametrize("cell", [_param(c) for c in FULL])
def test_station_matrix_cell(cell, tmp_path):
    r = run_cell(cell, tmp_path / cell.name)
    print("\n" + markdown([r]))
    c = r["checks"]
    figures = {k: v for k, v in r.items() if k not in ("checks", "link_stats")}
    assert c["clean_exit"], r["exit_codes"]
    assert c["rtt_matches"], figures
    assert c["one_way_true_matches"], figures
    assert c["one_way_est_within_bound"], figures
    assert c["thrust_within_T_max"], r["thrust_max_N"]
    assert c["holds_explained"], figures
    assert c["engaged_and_reached_wall"], figures
    assert c["e_p_within_bounds"], figures
    assert c["feedback_bounded"], figures
    if cell.cut_s > 0:
        assert c["hold_within_timeout"], figures
        assert c["no_resume_until_reengage"], figures
        assert c["feedback_zero_during_cut"], figures
    assert r["ok"], c


def test_station_matrix_cell_through_the_loopback_proxy(tmp_path, monkeypatch):
    """The no-root fallback (UDP impairment proxy on 127.0.0.1), forced here so CI, which is root,
    exercises it too. What it cannot model: see teleop.netem.loopback.REASON."""
    import teleop.netem.netns

    monkeypatch.setattr(teleop.netem.netns, "can_use_netns", lambda: (False, "forced for this test"))
    cell = next(c for c in QUICK if c.name == "d50_l1")
    r = run_cell(cell, tmp_path / cell.name)
    assert r["link_stats"] == {"backend": "loopback-proxy"}
    c = r["checks"]
    assert c["rtt_matches"] and c["one_way_true_matches"] and c["thrust_within_T_max"], r
    assert c["e_p_within_bounds"] and c["feedback_bounded"] and c["clean_exit"], r
