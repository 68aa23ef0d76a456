"""What chmpc can certify about a closed loop: value functions, Theorem 1, set estimates.

See ``docs/theory.md`` for what each certificate assumes, guarantees and checks.
"""

from chmpc.certificates.analysis import Certificate, analyze, analyze_states, predicted_states
from chmpc.certificates.beta import DENOMINATOR_TOL
from chmpc.certificates.sets import SetCertificate
from chmpc.certificates.theorem1 import (
    alpha_from_beta,
    beta_threshold,
    stability_constraint_horizon,
)
from chmpc.certificates.value_functions import (
    ValueFunctionEvaluator,
    ValueFunctions,
    value_functions,
)

__all__ = [
    "Certificate",
    "DENOMINATOR_TOL",
    "SetCertificate",
    "ValueFunctionEvaluator",
    "ValueFunctions",
    "alpha_from_beta",
    "analyze",
    "analyze_states",
    "beta_threshold",
    "predicted_states",
    "stability_constraint_horizon",
    "value_functions",
]
