"""The paper's experiments (Kim et al., Section V) as reproducible lockstep scenarios.

Each scenario (:mod:`sim_backend.experiments.registry`) names a world (``sim_backend/scenarios`` or
``sim_backend/experiments/worlds``), an operator profile (``sim_backend/operators``), one or more
*variants* (station config overrides, e.g. the proposed feedback vs the DOB baseline), a ``metrics``
function that turns the recorded signals into numbers and :class:`~.spec.Claim` checks, and a
``figures`` function drawing the paper-style plots. ``teleop scenario run NAME`` writes
``metrics.json`` + PNGs; ``teleop scenario report`` collects them into ``docs/results.md``.
"""

from sim_backend.experiments.runner import ExperimentResult, run_experiment
from sim_backend.experiments.spec import Claim, ExperimentSpec, Variant

__all__ = ["Claim", "ExperimentResult", "ExperimentSpec", "Variant", "run_experiment"]
