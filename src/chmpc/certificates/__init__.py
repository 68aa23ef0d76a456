"""What chmpc can certify about a closed loop: value functions, Theorem 1, set estimates.

* :mod:`~chmpc.certificates.value_functions` -- ``V_0 .. V_N`` of the tail problems;
* :mod:`~chmpc.certificates.theorem1` -- alpha from beta, beta*(M), the stability horizon;
* :mod:`~chmpc.certificates.horizons` -- the constraint horizons M' Theorem 1 may use;
* :mod:`~chmpc.certificates.beta`, :mod:`~chmpc.certificates.near_origin` -- the inequalities
  of Assumption 1 at states, in closed form near the origin;
* :mod:`~chmpc.certificates.proof_set` -- exactly the inequalities the proof uses along a loop;
* :mod:`~chmpc.certificates.a_posteriori`, :mod:`~chmpc.certificates.bracket` -- the
  a-posteriori alpha and the bracket on the infinite-horizon optimum;
* :mod:`~chmpc.certificates.analysis` -- :func:`analyze` (every certificate of a loop) and
  :func:`analyze_states`; :mod:`~chmpc.certificates.sets` -- the estimate over a set;
* :mod:`~chmpc.certificates.kept` -- tail controllers kept between calls, shared by equal
  controllers (:func:`set_tail_cache` turns it off).

See ``docs/theory.md`` for what each certificate assumes, guarantees and checks.
"""

from chmpc.certificates.a_posteriori import APosterioriBound, a_posteriori_bound
from chmpc.certificates.analysis import (
    SAMPLE_SETS,
    Certificate,
    analyze,
    analyze_states,
    predicted_states,
)
from chmpc.certificates.beta import DENOMINATOR_TOL
from chmpc.certificates.bracket import OptimalityBracket, fully_constrained, optimality_bracket
from chmpc.certificates.horizons import AdmissibleHorizons, admissible_horizons
from chmpc.certificates.kept import clear_tail_cache, set_tail_cache, tail_cache_info
from chmpc.certificates.sets import SetCertificate, set_estimate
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
    "APosterioriBound",
    "AdmissibleHorizons",
    "Certificate",
    "DENOMINATOR_TOL",
    "OptimalityBracket",
    "SAMPLE_SETS",
    "SetCertificate",
    "ValueFunctionEvaluator",
    "ValueFunctions",
    "a_posteriori_bound",
    "admissible_horizons",
    "alpha_from_beta",
    "analyze",
    "analyze_states",
    "beta_threshold",
    "clear_tail_cache",
    "fully_constrained",
    "optimality_bracket",
    "predicted_states",
    "set_estimate",
    "set_tail_cache",
    "stability_constraint_horizon",
    "tail_cache_info",
    "value_functions",
]
