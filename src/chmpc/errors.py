"""Exception types raised by chmpc.

Every error that chmpc raises on bad input is a :class:`ChmpcError` whose message names the
offending argument (or scenario key), so that the command line can print it as one line.
"""

from __future__ import annotations


def _printable(message: str) -> str:
    r"""``message`` on one line: control characters from user data (a key ``"a\\nb"``) escaped."""
    if message.isprintable():
        return message
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode() for ch in message)


class ChmpcError(Exception):
    """Base class of every error that chmpc raises on purpose.

    Its message is always one printable line: control characters (a newline or a NUL in a
    user's key or name) are shown escaped.
    """

    def __init__(self, *args) -> None:
        if args and isinstance(args[0], str):
            args = (_printable(args[0]), *args[1:])
        super().__init__(*args)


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
