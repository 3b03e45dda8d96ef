"""Paper V.C (Fig. 6-7): pulled off its desired pose (+x, +y, then a yawing tip pull), the vehicle's
feedback agrees with the displacement direction: cosine > 0.9 in >= 95 % of the out-of-bound samples
with feedback rendered, per axis; the handle follows."""

from __future__ import annotations

import dataclasses

import pytest

from sim_backend.experiments import registry
from sim_backend.experiments.runner import run_experiment
from tests.scenarios.claims import check


@pytest.fixture(scope="module")
def pull(scenario):
    return scenario("external_pull")


@pytest.mark.parametrize("cid", ["pull1_+x_force_direction", "pull2_+y_force_direction",
                                 "pull3_+y_force_direction", "pull3_yaw_torque_direction"])
def test_feedback_direction_agrees_with_displacement(pull, cid):
    _, rec = pull
    assert check(rec, cid, ">=", 0.95) >= 0.95


def test_every_pull_drives_the_error_out_of_bounds_and_moves_the_handle(pull):
    _, rec = pull
    pulls = rec["metrics"]["pulls"]
    assert [p["direction"] for p in pulls] == ["+x", "+y", "+y"]
    for p in pulls:
        assert p["e_p_max_m"] > 0.025 and p["feedback_force_max_N"] > 0.5
        assert p["handle_offset_max_m"] > 0.02 and p["handle_cos_median"] > 0.9
    assert pulls[2]["e_R_max_deg"] > 5.0  # the yawing pull exceeds theta_R


def test_runs_are_deterministic_for_a_seed(tmp_path):
    prof = tmp_path / "p.toml"
    prof.write_text('duration_s = 4.0\n[[input]]\nt = 1.0\nengage = true\nmode = "full"\n'
                    '[hand]\n[[hand.segments]]\nkind = "none"\n')
    spec = dataclasses.replace(registry.get("external_pull"), operator_short=str(prof))
    a, b = (run_experiment(spec, short=True, seed=5, figures=False) for _ in range(2))
    ra, rb = a.runs["run"], b.runs["run"]
    assert (ra.a["p_world"] == rb.a["p_world"]).all() and (ra.a["w_filt_world"] == rb.a["w_filt_world"]).all()
