"""The NLP path: nonlinear systems, costs and CBFs, and the NMPC (CasADi + IPOPT).

Same index conventions as the QP path (``docs/theory.md``).  CasADi is imported on first use
(``pip install 'chmpc[nonlinear]'``).
"""

from chmpc.nonlinear.barriers import Barrier, NonlinearCBF
from chmpc.nonlinear.constraints import NonlinearConstraints
from chmpc.nonlinear.controller import IPOPT_DEFAULTS, NLPInfo, NonlinearMPC
from chmpc.nonlinear.cost import NonlinearCost
from chmpc.nonlinear.problem import NonlinearProblem
from chmpc.nonlinear.system import NonlinearSystem

__all__ = [
    "Barrier",
    "IPOPT_DEFAULTS",
    "NLPInfo",
    "NonlinearCBF",
    "NonlinearConstraints",
    "NonlinearCost",
    "NonlinearMPC",
    "NonlinearProblem",
    "NonlinearSystem",
]
