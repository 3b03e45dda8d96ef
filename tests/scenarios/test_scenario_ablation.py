"""Paper V.F (Fig. 10): static push into a wall at a constant 0.15 m/s, with and without the saturation
filter, both with a robust-integral bound nu_p_max = 30 N (integral authority beyond the thrust budget).
Without the filter a rotor saturates and the vehicle leaves its bounds; with it every rotor stays below
T_max (the filter's threshold is T_max - T_margin) and the vehicle stays within its bounds."""

from __future__ import annotations

import pytest

from tests.scenarios.claims import check

T_MAX = 10.0  # [N]
E_P_MAX = 0.025  # [m]


@pytest.fixture(scope="module")
def abl(scenario):
    return scenario("ablation_saturation")


def test_without_the_filter_a_rotor_reaches_T_max(abl):
    _, rec = abl
    assert check(rec, "nofilter_reaches_T_max", ">=", T_MAX) >= T_MAX
    assert rec["metrics"]["nofilter"]["thrust_applied_max_N"] == pytest.approx(T_MAX)


def test_with_the_filter_every_rotor_stays_below_T_max_within_bounds(abl):
    _, rec = abl
    assert check(rec, "filter_thrust_below_T_max", "<=", T_MAX) <= T_MAX
    assert check(rec, "filter_within_bounds", "<=", E_P_MAX) <= E_P_MAX
    assert check(rec, "filter_attitude_within_bounds", "<=", 0.0872665) <= 0.0872665  # 5 deg


def test_saturation_feedback_points_away_from_the_wall(abl):
    _, rec = abl
    assert check(rec, "saturation_feedback_away", ">=", 0.9) >= 0.9
    f = rec["metrics"]["filter"]
    assert f["saturation_active_fraction"] > 0.05 and f["saturation_feedback_mean_N"][0] < 0


def test_command_is_constant_0_15_m_s(abl):
    res, _ = abl
    for r in res.runs.values():
        v = r.m["xi_c"][(r.t > r.engaged_from + 1.0), 0]
        assert abs(v.mean() - 0.15) < 0.01 and v.std() < 0.005


def test_without_the_filter_the_lateral_deviation_grows_beyond_the_bound(abl):
    _, rec = abl
    assert check(rec, "nofilter_lateral_deviation", ">", E_P_MAX) > E_P_MAX
