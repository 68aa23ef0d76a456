"""The text of a closed loop (:class:`~chmpc.simulation.result.ClosedLoopResult`): what ``chmpc simulate`` prints."""

from __future__ import annotations

from typing import Any

from chmpc._validation import duration, fmt

__all__ = ["closed_loop_summary", "feature_lines", "uncertainty_lines"]


def closed_loop_summary(res: Any, title: str = "closed loop", note: str = "") -> str:
    """A closed loop as text: status, cost, safety, solve times, features, why it stopped.

    Parameters
    ----------
    res : ClosedLoopResult
    title : str
        The start of the first line (``chmpc simulate`` puts ``scenario NAME`` there).
    note : str
        Put after ``M=...`` on the first line (the CLI's note on the paper's convention).

    Returns
    -------
    str
        The text ``chmpc simulate`` prints (one line per fact, each ending in a newline).
    """
    v0 = "V_N(y(0))" if res.measured_states is not None else "V_N(x0)"
    if res.min_barrier is None:
        barrier = "no barriers"
    else:
        barrier = f"smallest barrier value {fmt(res.min_barrier)}"
    if res.max_state_violation is None:
        margin = "no state constraints"
    else:
        margin = (
            f"smallest state-constraint margin {fmt(-res.max_state_violation)} (>= 0: satisfied)"
        )
    text = (
        f"{title}: N={res.N} M={res.M}{note} solver={res.solver}\n"
        f"  status {res.status} after {res.T} steps (converged: {res.converged})\n"
        f"  closed-loop cost J = {fmt(res.J if res.T else None)}   {v0} ="
        f" {fmt(res.open_loop_value)}\n"
        f"  {barrier}   {margin}\n"
        f"  solve time median {duration(res.solve_time_median)},"
        f" p90 {duration(res.solve_time_p90)}\n"
    )
    text += uncertainty_lines(res) + feature_lines(res)
    if res.failure is not None and res.status == "diverged":
        text += f"  stopped: the state diverged at step {res.failure['step']}\n"
    elif res.failure is not None:
        text += f"  stopped: solve failed at step {res.failure['step']} ({res.failure['status']})\n"
    if res.shifted.any():
        text += f"  {int(res.shifted.sum())} step(s) applied a shifted previous plan\n"
    return text


def feature_lines(res: Any) -> str:
    """Lines on the tracking error, the steady state and the soft groups of a closed loop.

    Parameters
    ----------
    res : ClosedLoopResult

    Returns
    -------
    str
        One line per feature the loop has (``""`` without any).
    """
    lines = []
    ss = res.steady_state
    if ss is not None and not ss.exact:
        lines.append(f"  set-point not reached exactly: {ss.note}")
    if res.tracking_error is not None:
        what = "outputs" if res.outputs is not None else "states"
        names = res.output_names if res.outputs is not None else res.state_names
        lines.append(
            f"  tracking error ({what} {', '.join(names)}): rms {fmt(res.tracking_error_rms)},"
            f" largest {fmt(res.tracking_error_max)}, at the last step"
            f" {fmt(res.tracking_error_final)}"
        )
    for name, g in res.soft.items():
        slack = g["slack"]
        top = float(max((v for v in slack if v == v), default=float("nan")))
        viol = g["max_violation"]
        kept = "kept" if viol is not None and viol <= 1e-9 else "violated"
        lines.append(
            f"  soft '{name}': largest slack {fmt(top if top == top else None)}, largest"
            f" violation along the loop {fmt(viol)} ({kept})"
        )
    return "".join(line + "\n" for line in lines)


def uncertainty_lines(res: Any) -> str:
    """What a loop with a plant, a disturbance or measurement noise ran with, and its safety.

    Parameters
    ----------
    res : ClosedLoopResult

    Returns
    -------
    str
        One line for the nominal loop (is it safe), two otherwise.
    """
    safe = "yes" if res.safe else "no"
    if res.is_nominal:
        return f"  safe (every state satisfies every barrier and state constraint): {safe}\n"
    unc = res.uncertainty
    parts = [f"plant {unc['plant'] or 'the model'}"]
    for key, label in (("disturbance", "disturbance"), ("measurement_noise", "measurement noise")):
        parts.append(f"{label} {unc[key]['kind'] if unc[key] else 'none'}")
    seed = "-" if res.seed is None else str(res.seed)
    return (
        f"  not the nominal loop: {', '.join(parts)}; seed {seed}\n"
        f"  safe on the true states (every barrier and state constraint): {safe}\n"
    )
