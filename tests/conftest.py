"""Shared fixtures of the chmpc test suite (reference implementations live in helpers.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

# make ``import helpers`` work under every pytest import mode
sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import random_system as _random_system  # noqa: E402
from hypothesis import settings  # noqa: E402

from chmpc.scenarios.loader import load_scenario  # noqa: E402

# Hypothesis draws the same examples on every run, so that a run's result depends on the code
# alone (CI must not fail on a draw no one can reproduce); CHMPC_HYPOTHESIS_EXPLORE=1 draws
# fresh ones (and prints how to reproduce a failure): run it before a change lands.
settings.register_profile("reproducible", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(
    "explore" if os.environ.get("CHMPC_HYPOTHESIS_EXPLORE") == "1" else "reproducible"
)


@pytest.fixture(scope="session")
def paper_scenario():
    """The built-in scenario of Section IV of the paper (N = 20, M = 5)."""
    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_problem(paper_scenario):
    """The MPCProblem of the built-in paper scenario."""
    return paper_scenario.problem


@pytest.fixture
def make_random_system():
    """Factory ``make_random_system(seed, n=None, m=None, rho=None)`` of stabilizable systems."""
    return _random_system


@pytest.fixture
def rng():
    """A seeded numpy Generator."""
    return np.random.default_rng(12345)


OPTIONAL_TEST_MODULES = {
    "casadi": "the nonlinear tests (tests/test_nonlinear.py)",
    "pandas": "the Parquet export test and the to_pandas tests (tests/test_result_views.py)",
    "pyarrow": "the Parquet export test",
}
"""Packages of the optional test group ``test-all`` and the tests that skip without them."""


def pytest_configure(config):
    """osqp warns about a future default on every solve; not ours to fix.

    With ``CHMPC_ALL_TESTS=1`` (CI) every optional test package must be installed, so that
    no test is skipped for a missing package.
    """
    config.addinivalue_line(
        "filterwarnings", "ignore:The default value of raise_error:PendingDeprecationWarning"
    )
    if os.environ.get("CHMPC_ALL_TESTS") == "1":
        import importlib.util

        missing = [m for m in OPTIONAL_TEST_MODULES if importlib.util.find_spec(m) is None]
        if missing:
            raise pytest.UsageError(
                "CHMPC_ALL_TESTS=1 but "
                + ", ".join(missing)
                + " missing (needed by "
                + "; ".join(sorted({OPTIONAL_TEST_MODULES[m] for m in missing}))
                + "): pip install -e '.[test-all]'"
            )
