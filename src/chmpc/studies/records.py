"""What a sweep computes: one :class:`PointResult` per point, timings, and a task's record."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

__all__ = ["PointResult", "PointTiming", "TaskRecord"]


@dataclass(frozen=True)
class PointResult:
    """The deterministic result of one sweep point (one row of the ``results`` table).

    ``None`` means "not computed" (e.g. no certificate was asked for) or "not available"
    (e.g. no bound because ``alpha <= 0``).

    Attributes
    ----------
    key : str
        sha256 of the scenario content and the point's parameters.
    idx : int
        Position of the point in the sweep's order (settings, then initial states).
    N, M : int
        Prediction and constraint horizon.
    gamma : float or None
        The CBF decay rate of every barrier (``None``: the scenario's own).
    x0 : tuple of float
        Initial state.
    seed : int or None
        The seed of the loop's disturbance and measurement noise (``None``: nothing drawn).
    status : str or None
        Closed loop: ``"ok"`` (converged), ``"infeasible"``, ``"max_steps"``; ``"error"`` when
        the point raised a chmpc error (see ``error``).
    converged : bool or None
    T : int or None
        Applied steps.
    J : float or None
        Closed-loop cost.
    V_N0 : float or None
        ``V_N(x0)`` (``None`` if the first solve failed).
    min_barrier, max_state_violation : float or None
        Over the closed-loop states (the true states of a loop with uncertainty).
    safe : bool or None
        Whether every true state satisfies every barrier and state polytope
        (:attr:`~chmpc.simulation.ClosedLoopResult.safe`).
    failure_step : int or None
        Step of the failed solve for an infeasible closed loop (0: infeasible start).
    solves : int
        QP solves spent on the point (closed loop, certificate and state certificate).
    iterations : int or None
        Solver iterations of the closed loop.
    cert_beta, cert_alpha, cert_bound, cert_beta_trajectory : float or None
        Theorem 1 along the closed loop (:func:`chmpc.certificates.analyze`; ``cert_beta_trajectory``
        only with ``certificate_samples = "predicted"`` or ``"trajectory"``).
    cert_theorem_applies, cert_alpha_J_le_VN : bool or None
    cert_stability_M : int or None
        ``floor(r) + 1``.
    cert_bound_reason : str or None
    cert_samples : str or None
        The sample set of Theorem 1 (``"proof"``, ``"predicted"``, ``"trajectory"``).
    cert_M_eff : int or None
        The constraint horizon ``M'`` Theorem 1 was applied with.
    cert_uncovered : int or None
        Needed inequalities that could not be checked (then the theorem does not apply).
    post_alpha, post_bound : float or None
        The a-posteriori ``alpha`` along the loop and ``V_N(x0) / alpha`` (when positive).
    cert_sharp_alpha, cert_sharp_bound : float or None
        Theorem 1 with one bound per inequality (per step) and ``V_N(x0) / alpha`` where it
        applies (:mod:`chmpc.certificates.per_inequality`).
    cert_sharp_M_eff : int or None
        The ``M'`` of that alpha.
    full_V, full_ratio : float or None
        ``V_N^full(x0) <= V_inf(x0)`` and ``J / V_N^full(x0)``, the bound on the loop's
        suboptimality against the infinite-horizon optimum (``full_ratio`` is ``None`` where
        the bracket does not apply: a loop that did not converge, or a problem outside the
        certificates' scope).
    state_beta : float or None
        The largest beta-matrix entry at ``x0`` alone (:func:`chmpc.certificates.analyze_states`);
        the beta over a set of states is the largest of these.
    state_beta_row : int or None
        The row (condition) where it is attained.
    state_VN : float or None
        ``V_N(x0)`` (``None`` when infeasible).
    state_values_computed : bool or None
        Whether every value-function solve at ``x0`` succeeded.
    state_excluded : int or None
        Beta-matrix entries at ``x0`` not taken from the solver (denominator below tolerance
        or failed solve).
    state_uncovered : int or None
        Of those, the ones that could not be checked (no closed form near the origin).
    state_entries : str or None
        Every entry at ``x0`` as JSON, ``{"7a": {Ñ': value}, "7b": {n: value}}`` (``null``
        where uncovered, ``"inf"`` where a solve failed): a set's per-inequality alpha takes
        each row's largest over the samples.
    error : str or None
        The message of a chmpc error raised by the point.
    """

    key: str
    idx: int
    N: int
    M: int
    gamma: float | None
    x0: tuple[float, ...]
    seed: int | None = None
    status: str | None = None
    converged: bool | None = None
    T: int | None = None
    J: float | None = None
    V_N0: float | None = None
    min_barrier: float | None = None
    max_state_violation: float | None = None
    safe: bool | None = None
    failure_step: int | None = None
    solves: int = 0
    iterations: int | None = None
    cert_beta: float | None = None
    cert_alpha: float | None = None
    cert_bound: float | None = None
    cert_beta_trajectory: float | None = None
    cert_theorem_applies: bool | None = None
    cert_alpha_J_le_VN: bool | None = None
    cert_stability_M: int | None = None
    cert_bound_reason: str | None = None
    cert_samples: str | None = None
    cert_M_eff: int | None = None
    cert_uncovered: int | None = None
    post_alpha: float | None = None
    post_bound: float | None = None
    cert_sharp_alpha: float | None = None
    cert_sharp_bound: float | None = None
    cert_sharp_M_eff: int | None = None
    full_V: float | None = None
    full_ratio: float | None = None
    state_beta: float | None = None
    state_beta_row: int | None = None
    state_VN: float | None = None
    state_values_computed: bool | None = None
    state_excluded: int | None = None
    state_uncovered: int | None = None
    state_entries: str | None = None
    error: str | None = None

    @property
    def feasible(self) -> bool | None:
        """Whether the closed loop ran without a failed solve (``None`` without a closed loop)."""
        if self.status is None:
            return None
        return self.status in ("ok", "max_steps")

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (``x0`` as a list)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["x0"] = list(self.x0)
        return d


@dataclass(frozen=True)
class PointTiming:
    """Non-deterministic facts about one point: kept apart from :class:`PointResult`."""

    key: str
    seconds: float
    solve_seconds: float


@dataclass(frozen=True)
class TaskRecord:
    """What a worker returns for one task (chunk).

    Attributes
    ----------
    results : list of PointResult
    timings : list of PointTiming
    worker : str
        ``pid@host`` of the process that ran it.
    compute_seconds : float
        Wall time of the task inside the worker (controller builds included).
    build_seconds : float
        Of which building controllers.
    started, finished : float
        ``time.time()`` in the worker.
    """

    results: list[PointResult]
    timings: list[PointTiming]
    worker: str
    compute_seconds: float
    build_seconds: float
    started: float
    finished: float
