"""Suite-wide set-up: compile every numerical kernel before the first test.

Many tests start station processes with start-up deadlines; on a fresh clone the first of them would
otherwise spend those seconds compiling the numba kernels (sim_backend/precompile.py)."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _compiled_kernels():
    from sim_backend.precompile import precompile

    precompile()
