"""The QP path: condensed and sparse QPs, solver backends, the linear constraint-horizon MPC."""

from chmpc.linear.condensed import CondensedQP, prediction_matrices
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.linear.sparse import SparseQP

__all__ = ["CondensedQP", "ConstraintHorizonMPC", "SparseQP", "prediction_matrices"]
