"""QP solver backends behind one interface (:class:`Backend`), chosen by name."""

from chmpc.linear.backends.base import Backend, BackendResult, OptionSpec
from chmpc.linear.backends.daqp import DAQPBackend
from chmpc.linear.backends.osqp import OSQPBackend
from chmpc.linear.backends.qpmad import QPMADBackend
from chmpc.linear.backends.registry import DEFAULT_SOLVER, SOLVERS, make_backend

__all__ = [
    "Backend",
    "BackendResult",
    "DAQPBackend",
    "DEFAULT_SOLVER",
    "OSQPBackend",
    "OptionSpec",
    "QPMADBackend",
    "SOLVERS",
    "make_backend",
]
