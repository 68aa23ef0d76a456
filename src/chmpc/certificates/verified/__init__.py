"""Verified certificates over a polytope of starts (linear problems): a guarantee, not an estimate.

:func:`verify_set` returns a :class:`VerifiedSetCertificate`: either Theorem 1 (one bound per
inequality) for every start in the polytope, or a witness vertex where the MPC is infeasible.
"""

from chmpc.certificates.verified.branch_bound import RowBound
from chmpc.certificates.verified.result import WHAT_IS_VERIFIED, VerifiedSetCertificate
from chmpc.certificates.verified.verify import polytope_vertices, verify_set

__all__ = [
    "RowBound",
    "VerifiedSetCertificate",
    "WHAT_IS_VERIFIED",
    "polytope_vertices",
    "verify_set",
]
