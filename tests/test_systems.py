"""Linear systems: exact zero-order hold, the double integrator, python-control import."""

from __future__ import annotations

import control
import numpy as np
import pytest
from helpers import is_stabilizable, random_system
from scipy.signal import cont2discrete

from chmpc import LinearSystem, double_integrator
from chmpc.errors import ConfigurationError


@pytest.mark.parametrize("dt", [0.01, 0.2, 1.0, 3.5])
def test_zoh_double_integrator_closed_form(dt):
    sysm = LinearSystem.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], dt)
    np.testing.assert_allclose(sysm.A, [[1.0, dt], [0.0, 1.0]], rtol=0, atol=1e-14)
    np.testing.assert_allclose(sysm.B, [[dt**2 / 2], [dt]], rtol=1e-13, atol=1e-16)
    assert sysm.dt == dt and sysm.n_x == 2 and sysm.n_u == 1


@pytest.mark.parametrize("seed", range(5))
def test_zoh_matches_scipy_cont2discrete(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 3))
    Ac, Bc = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    dt = float(rng.uniform(0.05, 1.0))
    sysm = LinearSystem.from_continuous(Ac, Bc, dt)
    Ad, Bd, *_ = cont2discrete((Ac, Bc, np.eye(n), np.zeros((n, m))), dt, method="zoh")
    np.testing.assert_allclose(sysm.A, Ad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sysm.B, Bd, rtol=1e-10, atol=1e-12)
    # and, for invertible Ac, the textbook formula B = Ac^{-1} (e^{Ac dt} - I) Bc
    np.testing.assert_allclose(
        sysm.B, np.linalg.solve(Ac, (sysm.A - np.eye(n)) @ Bc), rtol=1e-8, atol=1e-10
    )


def test_zoh_of_a_scalar_first_order_system():
    a, b, dt = -2.0, 3.0, 0.3
    sysm = LinearSystem.from_continuous([[a]], [[b]], dt)
    assert sysm.A[0, 0] == pytest.approx(np.exp(a * dt), rel=1e-14)
    assert sysm.B[0, 0] == pytest.approx(b * (np.exp(a * dt) - 1) / a, rel=1e-13)


@pytest.mark.parametrize("dt", [0.1, 0.2])
def test_double_integrator_two_axes(dt):
    sysm = double_integrator(2, dt)
    A = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    B = np.array([[dt**2 / 2, 0], [0, dt**2 / 2], [dt, 0], [0, dt]])
    np.testing.assert_allclose(sysm.A, A, atol=1e-14)
    np.testing.assert_allclose(sysm.B, B, rtol=1e-13, atol=1e-16)
    assert (sysm.n_x, sysm.n_u, sysm.dt) == (4, 2, dt)
    # stepping: constant acceleration for one sample
    x = np.array([1.0, -1.0, 0.5, 0.0])
    u = np.array([2.0, -2.0])
    np.testing.assert_allclose(
        sysm.step(x, u),
        [1.0 + 0.5 * dt + dt**2, -1.0 - dt**2, 0.5 + 2 * dt, -2 * dt],
        atol=1e-14,
    )


def test_double_integrator_other_dims():
    s1, s3 = double_integrator(1, 0.5), double_integrator(3, 0.5)
    assert (s1.n_x, s1.n_u) == (2, 1) and (s3.n_x, s3.n_u) == (6, 3)
    np.testing.assert_allclose(s3.A[:3, 3:], 0.5 * np.eye(3))
    np.testing.assert_allclose(s3.B[:3], 0.125 * np.eye(3))


@pytest.mark.parametrize("dims", [0, -1, 1.5, True, "2"])
def test_double_integrator_bad_dims(dims):
    with pytest.raises(ConfigurationError, match="dims"):
        double_integrator(dims)


def test_from_statespace_continuous_with_dt():
    rng = np.random.default_rng(4)
    Ac, Bc = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    ss = control.ss(Ac, Bc, np.eye(3), np.zeros((3, 2)))
    sysm = LinearSystem.from_statespace(ss, dt=0.25)
    Ad, Bd, *_ = cont2discrete((Ac, Bc, np.eye(3), np.zeros((3, 2))), 0.25, method="zoh")
    np.testing.assert_allclose(sysm.A, Ad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sysm.B, Bd, rtol=1e-10, atol=1e-12)
    assert sysm.dt == 0.25


def test_from_statespace_discrete():
    A = [[1.0, 0.1], [0.0, 0.9]]
    B = [[0.0], [0.1]]
    ss = control.ss(A, B, [[1.0, 0.0]], [[0.0]], 0.1)
    sysm = LinearSystem.from_statespace(ss)
    np.testing.assert_array_equal(sysm.A, A)
    np.testing.assert_array_equal(sysm.B, B)
    assert sysm.dt == 0.1
    # a consistent dt is accepted, a different one is an error
    assert LinearSystem.from_statespace(ss, dt=0.1).dt == 0.1
    with pytest.raises(ConfigurationError, match="dt"):
        LinearSystem.from_statespace(ss, dt=0.2)


def test_from_statespace_errors():
    ss_c = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ConfigurationError, match="dt"):
        LinearSystem.from_statespace(ss_c)
    ss_unspec = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    with pytest.raises(ConfigurationError, match="sampling time"):
        LinearSystem.from_statespace(ss_unspec)
    with pytest.raises(ConfigurationError, match="sys"):
        LinearSystem.from_statespace("not a system", dt=0.1)
    with pytest.raises(ConfigurationError, match="dt"):
        LinearSystem.from_statespace(ss_c, dt=-0.1)


def test_system_is_immutable_and_copies_its_input():
    A = np.eye(2)
    B = np.ones((2, 1))
    sysm = LinearSystem(A, B, dt=0.1)
    A[0, 0] = 5.0
    assert sysm.A[0, 0] == 1.0
    with pytest.raises(ValueError):
        sysm.A[0, 0] = 2.0
    with pytest.raises(AttributeError):
        sysm.dt = 0.2


@pytest.mark.parametrize("seed", range(10))
def test_random_system_helper_is_stabilizable(seed):
    sysm = random_system(seed)
    assert is_stabilizable(sysm.A, sysm.B)
    assert random_system(seed).A.tobytes() == sysm.A.tobytes()  # seeded
