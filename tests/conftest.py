"""Shared fixtures of the chmpc test suite (reference implementations live in helpers.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

# make ``import helpers`` work under every pytest import mode
sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers import random_system as _random_system  # noqa: E402

from chmpc.scenarios.loader import load_scenario  # noqa: E402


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


def pytest_configure(config):
    """osqp warns about a future default on every solve; not ours to fix."""
    config.addinivalue_line(
        "filterwarnings", "ignore:The default value of raise_error:PendingDeprecationWarning"
    )
