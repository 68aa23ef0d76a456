"""What the per-step certificates share: a figure and a table of their per-step ratios."""

from __future__ import annotations

from typing import Any

__all__ = ["StepRatios"]


class StepRatios:
    """``plot()`` and ``to_pandas()`` of a certificate with one ratio per closed-loop step.

    :class:`~chmpc.certificates.a_posteriori.APosterioriBound` (the decrease ratio of each step)
    and :class:`~chmpc.certificates.per_inequality.PerInequality` (``alpha_k`` of each step).
    """

    def plot(self, ax: Any = None) -> Any:
        """The per-step ratio and its minimum (``ax``: draw into these axes).

        See :func:`chmpc.reports.plotting.plot_step_ratios`.  Returns the Matplotlib Figure.
        """
        from chmpc.reports.plotting import plot_step_ratios

        return plot_step_ratios(self, ax)

    def to_pandas(self) -> Any:
        """One row per closed-loop step: ``k`` and the ratio (``ratio`` or ``alpha_k``).

        See :func:`chmpc.reports.frames.ratios_frame` (needs pandas).
        """
        from chmpc.reports.frames import ratios_frame

        return ratios_frame(self)

    to_dataframe = to_pandas
