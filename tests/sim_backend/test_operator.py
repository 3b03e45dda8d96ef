"""Operator-hand model: scripted profiles and their wrenches."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend.operator import HandParams, HandSegment, OperatorHand
from teleop.config import from_dict, load_toml

Z = np.zeros(3)
P = np.array([0.0, 0.0, 0.6])
I3 = np.eye(3)


def test_no_hand_and_release_give_zero_wrench():
    assert np.all(OperatorHand.none().wrench(0.0, P, I3, np.ones(3), np.ones(3)) == 0.0)
    hand = OperatorHand(HandParams(segments=(HandSegment(kind="hold", duration=1.0), HandSegment(kind="release"))))
    hand.wrench(0.0, P, I3, Z, Z)
    assert np.all(hand.wrench(1.5, P + 0.1, I3, Z, Z) == 0.0)


def test_hold_is_a_spring_back_to_the_grasp_pose():
    pr = HandParams(segments=(HandSegment(kind="hold"),))
    hand = OperatorHand(pr)
    np.testing.assert_allclose(hand.wrench(0.0, P, I3, Z, Z), 0.0)  # grasps here
    w = hand.wrench(0.1, P + np.array([0.01, 0.0, 0.0]), I3, Z, Z)
    np.testing.assert_allclose(w[:3], [-pr.stiffness_t * 0.01, 0.0, 0.0])
    w = hand.wrench(0.1, P, I3, np.array([0.0, 0.2, 0.0]), Z)
    np.testing.assert_allclose(w[:3], [0.0, -pr.damping_t * 0.2, 0.0])


def test_move_reaches_the_offset_after_move_time_and_holds():
    seg = HandSegment(kind="move", offset=(0.05, 0.0, 0.0), rot_offset=(0.0, 0.0, 0.2), move_time=0.5)
    hand = OperatorHand(HandParams(segments=(seg,)))
    hand.wrench(0.0, P, I3, Z, Z)
    hand.wrench(0.25, P, I3, Z, Z)
    assert hand.p_target[0] == pytest.approx(0.025)  # quintic midpoint
    from teleop.lie import rot_z

    w = hand.wrench(2.0, P + np.array([0.05, 0.0, 0.0]), rot_z(0.2), Z, Z)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)  # on target: no force


def test_push_leans_towards_the_target_with_a_bounded_force():
    seg = HandSegment(kind="push", offset=(0.5, 0.0, 0.0), force_max=4.0)
    hand = OperatorHand(HandParams(segments=(seg,)))
    w = hand.wrench(0.0, P, I3, Z, Z)
    np.testing.assert_allclose(w[:3], [4.0, 0.0, 0.0])


def test_constant_wrench_ignores_motion():
    hand = OperatorHand.constant_wrench((1.0, 2.0, 3.0), (0.1, 0.0, 0.0))
    np.testing.assert_allclose(hand.wrench(3.0, P + 1, I3, np.ones(3), np.ones(3)), [1, 2, 3, 0.1, 0, 0])


def test_profile_loads_from_toml(tmp_path):
    path = tmp_path / "hand.toml"
    path.write_text(
        "stiffness_t = 300.0\n"
        '[[segments]]\nkind = "hold"\nduration = 1.0\n'
        '[[segments]]\nkind = "move"\nduration = 2.0\noffset = [0.05, 0.0, 0.0]\n'
        '[[segments]]\nkind = "release"\n'
    )
    pr = from_dict(HandParams, load_toml(path))
    hand = OperatorHand.from_toml(path)
    assert hand.params == pr
    assert [s.kind for s in pr.segments] == ["hold", "move", "release"]
    assert hand.segment(1.5)[0].kind == "move" and hand.segment(1.5)[1] == pytest.approx(0.5)
    assert hand.segment(10.0)[0].kind == "release"


def test_segment_lookup_is_right_for_any_time_order():
    """The cached segment index must not assume a monotonic clock (same result as a fresh lookup)."""
    kinds = (("hold", 0.5), ("move", 0.0), ("push", 1.0), ("release", 1.0))  # incl. a zero-length one
    segs = tuple(HandSegment(kind=k, duration=d) for k, d in kinds)
    hand = OperatorHand(HandParams(segments=segs))
    starts = np.cumsum([0.0] + [s.duration for s in segs])[:-1]
    for t in (0.0, 2.7, 0.2, 0.5, 0.49, 1.5, -1.0, 0.5, 3.0, 1.0, 0.0):
        i = max(int(np.searchsorted(starts, t, side="right")) - 1, 0)
        seg, ts = hand.segment(t)
        assert seg is segs[i] and ts == pytest.approx(t - starts[i])
