"""Short (CI) versions of the paper's experiments, each run once per test session.

``scenario(name)`` runs ``teleop scenario run NAME --short`` in-process (metrics.json written to a
temporary directory; figures only where a test asks for them) and caches the result.
"""

from __future__ import annotations

import json

import pytest

from sim_backend.experiments import registry
from sim_backend.experiments.runner import ExperimentResult, run_experiment


@pytest.fixture(scope="session")
def scenario(tmp_path_factory):
    cache: dict[str, tuple[ExperimentResult, dict]] = {}

    def get(name: str, figures: bool = False) -> tuple[ExperimentResult, dict]:
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            res = run_experiment(registry.get(name), short=True, out_dir=out, figures=figures)
            cache[name] = (res, json.loads((out / "metrics.json").read_text()))
        return cache[name]

    return get
