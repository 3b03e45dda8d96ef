"""Peer presence: a liveliness token's absence means "dead" only until the peer is heard again."""

from __future__ import annotations

import time
from types import SimpleNamespace

import zenoh

from teleop.transport import Presence


def _sample(kind: zenoh.SampleKind, role: str = "master") -> SimpleNamespace:
    return SimpleNamespace(key_expr=f"omniteleop/am1/alive/{role}", kind=kind)


def test_token_present_means_alive_whatever_was_received():
    pres = Presence()
    pres.on_sample(_sample(zenoh.SampleKind.PUT))
    assert pres.alive_or_heard("master", None)
    assert pres.alive_or_heard("master", 0)


def test_token_deleted_means_dead_until_a_message_arrives_after_the_deletion():
    pres = Presence()
    pres.on_sample(_sample(zenoh.SampleKind.PUT))
    before = time.monotonic_ns()
    pres.on_sample(_sample(zenoh.SampleKind.DELETE))
    gone = pres.changed_ns("master")
    assert not pres.is_alive("master")
    assert not pres.alive_or_heard("master", None)  # nothing heard at all
    assert not pres.alive_or_heard("master", before)  # the last message predates the deletion: dead
    assert pres.alive_or_heard("master", gone + 1)  # heard after it (a reconnect whose token got lost)


def test_no_token_ever_seen_but_messages_arriving_is_alive():
    pres = Presence()
    assert not pres.alive_or_heard("master", None)
    assert pres.alive_or_heard("master", time.monotonic_ns())


def test_roles_are_independent():
    pres = Presence()
    pres.on_sample(_sample(zenoh.SampleKind.PUT, "aerial"))
    pres.on_sample(_sample(zenoh.SampleKind.DELETE, "master"))
    assert pres.alive_or_heard("aerial", None)
    assert not pres.alive_or_heard("master", pres.changed_ns("master") - 1)
