"""Paper V.E (Fig. 9): the box between two tall obstacles is hooked at a nose-down pitch of at least
60 deg and lifted out. Strictly, the commanded rotor thrust briefly exceeds T_max (by ~2.5 %, for
~50 ms when the box is hooked at 97 % hover load); the applied thrust is clipped. Not reproduced
strictly -> xfail (the paper itself keeps a safety margin below the hard bound, Sec. V.F)."""

from __future__ import annotations

import pytest

from tests.scenarios.claims import check


@pytest.fixture(scope="module")
def pick(scenario):
    return scenario("pick_and_place")


def test_box_is_hooked_at_60_deg_pitch_or_steeper_and_lifted(pick):
    _, rec = pick
    assert check(rec, "pick_pitch", ">=", 60.0) >= 60.0  # deg
    assert check(rec, "box_lifted", ">=", 1.0) == 1.0
    assert rec["metrics"]["box_max_height_m"] > 0.6  # above the 0.55 m obstacles


def test_applied_thrust_never_exceeds_T_max_and_overshoot_is_brief(pick):
    _, rec = pick
    m = rec["metrics"]
    assert m["thrust_applied_max_N"] <= 10.0
    assert m["thrust_commanded_max_N"] <= 10.0 * 1.05  # within 5 % of T_max before the clip
    assert m["thrust_over_T_max_time_s"] <= 0.25


@pytest.mark.xfail(strict=True, reason="commanded ||T_i|| exceeds T_max by ~0.25 N for ~50 ms at the hook "
                   "(payload step at 97 % hover load); see docs/results.md")
def test_commanded_thrust_stays_within_T_max(pick):
    _, rec = pick
    assert check(rec, "thrust_within_limits_pick", "<=", 10.0) <= 10.0
