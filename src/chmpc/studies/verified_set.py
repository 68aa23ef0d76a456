"""The verified certificate over a scenario's safe set (a polytope of starts): :func:`verify_safe_set`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from chmpc.certificates.verified import VerifiedSetCertificate, polytope_vertices, verify_set
from chmpc.errors import ConfigurationError
from chmpc.studies.maps import DEFAULT_WINDOW, _ref
from chmpc.studies.sampling import SafeSet
from chmpc.studies.scenario_ref import ScenarioRef

__all__ = ["verify_safe_set"]


def verify_safe_set(
    scenario: str | Path | ScenarioRef,
    N: int | None = None,
    M: int | None = None,
    *,
    coords: Sequence[int | str] | None = None,
    base: Sequence[float] | None = None,
    lower=None,
    upper=None,
    margin: float = 0.0,
    default_bound: float | None = DEFAULT_WINDOW[1],
    rtol: float = 1e-3,
    max_simplices: int = 20_000,
    workers: int = 1,
    dask: str | None = None,
    route: str = "auto",
) -> VerifiedSetCertificate:
    """Verify Theorem 1 for every start in a scenario's safe set (a guarantee, or a witness).

    The set is that of :func:`~chmpc.studies.set_certificate.certify_set` (the state polytopes
    and barriers, within ``lower``/``upper`` on the varying ``coords``, the others at ``base``);
    its vertices go to :func:`chmpc.certificates.verified.verify_set`.

    Parameters
    ----------
    scenario : str, Path or ScenarioRef
    N, M : int, optional
        Default: the scenario's.
    coords, base, lower, upper, margin, default_bound
        The set, as for :func:`~chmpc.studies.set_certificate.certify_set`.
    rtol, max_simplices, workers, dask, route
        For :func:`~chmpc.certificates.verified.verify_set`.

    Returns
    -------
    VerifiedSetCertificate
    """
    sc = _ref(scenario).scenario
    Nv = sc.problem.N if N is None else int(N)
    Mv = (sc.problem.M if N is None else min(sc.problem.M, Nv)) if M is None else int(M)
    if not 0 <= Mv <= Nv:
        raise ConfigurationError(f"M: must satisfy 0 <= M <= N = {Nv}, got {Mv}")
    ss = SafeSet.from_scenario(sc, coords, base, lower, upper, margin, default_bound)
    vertices = ss.full(polytope_vertices(ss._A, ss._b))
    return verify_set(
        sc.controller(Nv, Mv),
        vertices,
        rtol=rtol,
        max_simplices=max_simplices,
        workers=workers,
        dask=dask,
        route=route,
    )
