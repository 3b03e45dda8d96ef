"""Paper V.D (Fig. 8): cart pulling, plug pulling, push-and-slide. The feedback points along the
expected interaction direction (towards the pulled object / against the wall normal) in >= 90 % of
the interacting samples with feedback rendered (cosine > 0.9), and each task completes."""

from __future__ import annotations

from tests.scenarios.claims import check


def test_cart_pull_feedback_points_to_the_cart_and_the_cart_moves_back(scenario):
    _, rec = scenario("cart_pull")
    assert check(rec, "pull_feedback_direction", ">=", 0.9) >= 0.9
    assert check(rec, "cart_moved", ">=", 0.2) >= 0.2  # m along the rail
    assert rec["metrics"]["pull_rendered_fraction"] > 0.2


def test_plug_pull_feedback_points_to_the_plug_and_the_plug_comes_out(scenario):
    _, rec = scenario("plug_pull")
    assert check(rec, "pull_feedback_direction", ">=", 0.9) >= 0.9
    assert check(rec, "plug_out", ">=", 1.0) == 1.0
    m = rec["metrics"]
    assert m["plug_peak_force_N"] >= 6.0 and m["plug_detach_s"] > 3.0  # pulled out, not knocked out


def test_push_and_slide_feedback_against_the_wall_and_the_tool_slides(scenario):
    _, rec = scenario("push_and_slide")
    assert check(rec, "push_feedback_direction", ">=", 0.9) >= 0.9
    assert check(rec, "slid_along_wall", ">=", 0.1) >= 0.1  # m
    assert rec["metrics"]["wall_force_max_N"] > 2.0
