"""Claim checks shared by the scenario tests."""

from __future__ import annotations

import pytest


def check(record: dict, cid: str, op: str, threshold: float) -> float:
    """The claim as stated in the test must be the claim in metrics.json; return its measured value."""
    c = record["claims"][cid]
    assert (c["op"], c["threshold"]) == (op, pytest.approx(threshold)), c
    assert c["measured"] is not None, c
    return c["measured"]
