"""Paper V.B (Fig. 4-5): in hover with model mismatch the proposed feedback is exactly zero (from the
moment teleoperation engages), the momentum-based DOB baseline's is not (and it drifts)."""

from __future__ import annotations

import pytest

from tests.scenarios.claims import check


@pytest.fixture(scope="module")
def ff(scenario):
    return scenario("free_flight", figures=True)


def test_proposed_feedback_is_exactly_zero_in_steady_hover(ff):
    res, rec = ff
    assert check(rec, "filter_feedback_zero", "<=", 0.0) == 0.0
    assert check(rec, "filter_error_in_bounds", "<=", 0.025) <= 0.025  # e_p^M, paper V.A


def test_proposed_feedback_is_zero_while_engaging(ff):
    _, rec = ff
    assert check(rec, "filter_feedback_zero_engage", "<=", 0.0) == 0.0
    assert rec["metrics"]["filter_engage_transient_e_p_max_m"] <= 0.025  # re-anchored, integrals kept


def test_dob_baseline_feedback_is_clearly_nonzero_and_drifts(ff):
    res, rec = ff
    assert check(rec, "dob_feedback_nonzero", ">=", 0.02) >= 0.02  # N rms
    assert check(rec, "dob_feedback_drifts", ">=", 0.01) >= 0.01  # N between first/last quarter
    m = rec["metrics"]
    assert m["dob_feedback_force_max_N"] > 5 * max(m["filter_feedback_force_max_N"], 1e-3)


def test_metrics_json_documents_both_variants_and_the_figure(ff):
    res, rec = ff
    assert rec["short"] is True and rec["scenario"] == "free_flight"
    assert set(rec["variants"]) == {"filter", "dob"}
    assert rec["variants"]["dob"]["aerial_overrides"] == ['core.feedback="dob"']
    assert rec["figures"] == ["free_flight.png"]
    assert (res.out_dir / "free_flight.png").stat().st_size > 10_000
    assert rec["passed"] is True
