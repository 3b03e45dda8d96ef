"""Paper V.E (Fig. 9): the box between two tall obstacles is hooked at a nose-down pitch of at least
60 deg and lifted out, and no commanded rotor thrust exceeds T_max on the way: the saturation filter
enforces T_max - T_margin (the paper's safety margin, Sec. V.F), which absorbs the discrete-time
overshoot when the payload is hooked near the edge of the thrust budget."""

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


def test_thrust_never_exceeds_T_max(pick):
    _, rec = pick
    m = rec["metrics"]
    assert check(rec, "thrust_within_limits_pick", "<=", 10.0) <= 10.0
    assert check(rec, "thrust_within_limits_run", "<=", 10.0) <= 10.0
    assert m["thrust_applied_max_N"] <= 10.0
    assert m["thrust_over_T_max_time_s"] == 0.0
