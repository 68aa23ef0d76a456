"""Exception types raised by chmpc.

Every error that chmpc raises on bad input is a :class:`ChmpcError` whose message names the
offending argument (or scenario key), so that the command line can print it as one line.
"""

from __future__ import annotations


class ChmpcError(Exception):
    """Base class of every error that chmpc raises on purpose."""


class ConfigurationError(ChmpcError, ValueError):
    """An argument has the wrong shape, type or value (the message names it)."""


class ScenarioError(ConfigurationError):
    """A scenario file is missing, malformed or fails validation (the message names the key)."""


class InfeasibleError(ChmpcError, RuntimeError):
    """An MPC problem had no solution and the chosen policy was to raise.

    Attributes
    ----------
    step : int or None
        Closed-loop step at which the solve failed (``None`` outside a closed loop).
    state : numpy.ndarray or None
        The state at which the solve failed.
    status : str
        The solver status that was returned.
    """

    def __init__(self, message: str, *, step=None, state=None, status: str = "infeasible"):
        super().__init__(message)
        self.step = step
        self.state = state
        self.status = status
