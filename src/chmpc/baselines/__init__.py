"""The usual alternatives to a constraint horizon, and the comparison against them."""

from chmpc.baselines.cbf_filter import CBFQPFilter, lqr_gain
from chmpc.baselines.clf_cbf import CLFCBFQP
from chmpc.baselines.compare import DEFAULT_GAMMAS, Comparison, compare, gamma_sweep
from chmpc.baselines.mpc_variants import DistanceConstraintMPC, full_horizon_mpc_cbf, with_gamma

__all__ = [
    "CBFQPFilter",
    "CLFCBFQP",
    "Comparison",
    "DEFAULT_GAMMAS",
    "DistanceConstraintMPC",
    "compare",
    "full_horizon_mpc_cbf",
    "gamma_sweep",
    "lqr_gain",
    "with_gamma",
]
