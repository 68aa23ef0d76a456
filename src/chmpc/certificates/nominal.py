"""Whether a closed loop is the nominal one that the certificates speak about.

Theorem 1, the a-posteriori ``alpha`` and the optimum bracket are statements about the
nominal closed loop ``x(k+1) = f(x(k), mu_N(x(k)))`` of the controller's own model.  A loop
on another plant, with a disturbance or with measurement noise
(:mod:`chmpc.simulation.uncertain`) is not that loop, so none of them is claimed for it.
"""

from __future__ import annotations

__all__ = ["not_nominal_reason"]


def not_nominal_reason(closed_loop) -> str | None:
    """Why ``closed_loop`` is not the nominal closed loop, in words, or ``None`` if it is."""
    unc = getattr(closed_loop, "uncertainty", None)
    if unc is None:
        return None
    what = []
    if unc.get("plant") is not None:
        what.append(f"plant {unc['plant']}")
    for key, label in (("disturbance", "disturbance"), ("measurement_noise", "measurement noise")):
        if unc.get(key) is not None:
            what.append(f"{label} {unc[key].get('kind', '?')}")
    return (
        f"not the nominal closed loop ({', '.join(what) or 'uncertainty given'}): the"
        " certificates hold for the nominal loop only"
    )
