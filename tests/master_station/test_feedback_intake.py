"""Feedback intake: age check, ramp to zero, clamp, rejection, W -> O rotation."""

from __future__ import annotations

import numpy as np
import pytest

from master_station.feedback_intake import FeedbackIntake, FeedbackParams
from teleop.lie import rot_z

DT = 1e-3
W = np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.1])


def test_fresh_feedback_passes_rotated_into_the_operator_frame():
    fb = FeedbackIntake(FeedbackParams(), rot_z(np.pi / 2), DT)
    w = fb.update(W, 0.01)
    np.testing.assert_allclose(w, [0.0, -2.0, 0.0, 0.0, 0.0, 0.1], atol=1e-12)  # W x = -O y


def test_stale_feedback_ramps_linearly_to_zero_and_stays_there():
    pr = FeedbackParams()
    fb = FeedbackIntake(pr, np.eye(3), DT)
    fb.update(W, 0.0)
    norms = []
    for _ in range(int((pr.timeout + pr.ramp_time + 0.2) / DT)):
        norms.append(np.linalg.norm(fb.update(None)[:3]))  # nothing new arrives
    norms = np.array(norms)
    t = DT * np.arange(1, len(norms) + 1)
    assert np.all(norms[t <= pr.timeout - 1e-9] == pytest.approx(2.0))
    mid = pr.timeout + 0.5 * pr.ramp_time
    assert norms[np.argmin(abs(t - mid))] == pytest.approx(1.0, abs=0.02)
    assert np.all(np.diff(norms) <= 1e-12)  # monotone: never pushes back up
    assert np.all(norms[t >= pr.timeout + pr.ramp_time + 1e-9] == 0.0)


def test_an_old_sample_is_ramped_by_its_own_age():
    pr = FeedbackParams()
    fb = FeedbackIntake(pr, np.eye(3), DT)
    assert np.all(fb.update(W, pr.timeout + pr.ramp_time + 0.01) == 0.0)
    assert np.linalg.norm(fb.update(W, pr.timeout + 0.25 * pr.ramp_time)[:3]) == pytest.approx(1.5)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0, 0, 0, 0, 0]), np.array([np.inf, 0, 0, 0, 0, 0]), np.ones(5)])
def test_non_finite_or_malformed_is_rejected_and_treated_as_missing(bad):
    fb = FeedbackIntake(FeedbackParams(), np.eye(3), DT)
    fb.update(W, 0.0)
    w = fb.update(bad, 0.0)
    assert fb.rejected == 1
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w, W)  # the last good sample, still fresh
    assert fb.age == pytest.approx(DT)  # ... but ageing


def test_clamped_to_what_the_hand_may_feel_direction_kept():
    pr = FeedbackParams()
    fb = FeedbackIntake(pr, np.eye(3), DT)
    big = np.array([30.0, 40.0, 0.0, 0.0, 5.0, 0.0])
    w = fb.update(big, 0.0)
    assert np.linalg.norm(w[:3]) == pytest.approx(pr.force_max)
    assert np.linalg.norm(w[3:]) == pytest.approx(pr.torque_max)
    np.testing.assert_allclose(w[:3] / np.linalg.norm(w[:3]), [0.6, 0.8, 0.0])


def test_never_received_is_missing_not_malformed():
    fb = FeedbackIntake(FeedbackParams(), np.eye(3), DT)
    w = fb.update(np.zeros(6), float("inf"))
    assert fb.rejected == 0 and np.all(w == 0.0) and fb.scale == 0.0
