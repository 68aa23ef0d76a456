"""CBF forms: relaxed decay rates and higher-order barriers
=========================================================

The CBF forms of the MPC-DCBF literature on a double integrator (docs/cbf_forms.md).

1. **Relaxed decay rate.**  A wall ``h = 0.5 - p >= 0`` ahead of a double integrator (exact
   ZOH, dt = 0.1 s, ``|a| <= 2``) that starts at ``p = -1`` moving at 2 towards it.  With
   ``gamma = 0.1`` the plain DCBF asks ``h(x(1)) >= 0.9 h(x(0))``: braking from speed 2 cannot,
   so the MPC is infeasible at ``x(0)`` for every horizon.  The relaxed form
   ``h(x(i+1)) >= omega_i 0.9 h(x(i))`` (``omega_i >= 0`` priced by ``p = 100``) is feasible
   at every step of the closed loop for N = 3 .. 8, and h stays >= 0.
2. **Relative degree 2.**  With the forward-Euler double integrator (``B = [0; dt]``) the
   position barrier ``h = -0.3 - p`` (a wall between the start and the target) has ``c B = 0``:
   the plain condition at step 0 has no input in it.  With ``M = 1`` the plain MPC drives into
   a state where that condition fails whatever the input (infeasible after a few steps); the
   higher-order DCBF (``psi_1 = h(x+) - 0.8 h``, ``psi_1(x(i+1)) >= 0.8 psi_1(x(i))``) brakes in
   time and waits at the wall with ``h, psi_1 >= 0``.

Run: ``python examples/cbf_forms.py`` (about 2 s; prints two tables).
"""

from __future__ import annotations

import numpy as np

from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    HigherOrderCBF,
    InputBox,
    LinearSystem,
    MPCProblem,
    QuadraticCost,
    RelaxedCBF,
    simulate,
)

DT = 0.1
A = np.array([[1.0, DT], [0.0, 1.0]])
B_ZOH = np.array([[0.5 * DT**2], [DT]])  # exact zero-order hold: c B != 0 for h(p)
B_EULER = np.array([[0.0], [DT]])  # forward Euler: the position barrier has relative degree 2
COST = QuadraticCost(np.diag([1.0, 0.1]), np.array([[0.1]]))
BOX = InputBox([-2.0], [2.0])


def loop(B, barrier, N, M, x0, max_steps=400):
    """The closed loop of the MPC with one barrier (stops at an infeasible step)."""
    prob = MPCProblem(LinearSystem(A, B), COST, Constraints(inputs=BOX, barriers=[barrier]), N, M)
    return simulate(ConstraintHorizonMPC.from_problem(prob), x0, max_steps, on_infeasible="stop")


def relaxed_table(Ns=range(3, 9)):
    """Plain against relaxed DCBF from the fast start, M = N: ``{N: (plain, relaxed)}``."""
    x0 = np.array([-1.0, 2.0])
    wall = dict(c=[-1.0, 0.0], d=0.5, gamma=0.1, name="wall")
    return {
        N: (
            loop(B_ZOH, AffineCBF(**wall), N, N, x0),
            loop(B_ZOH, RelaxedCBF(**wall, penalty=100.0), N, N, x0),
        )
        for N in Ns
    }


def relative_degree_two(N=10, M=1):
    """Plain DCBF against the higher-order DCBF on a relative-degree-2 barrier."""
    x0 = np.array([-1.5, 1.0])
    plain = loop(B_EULER, AffineCBF([-1.0, 0.0], -0.3, 0.2, name="wall"), N, M, x0, 60)
    hocbf = HigherOrderCBF([-1.0, 0.0], -0.3, name="wall", gammas=(0.2, 0.2))
    return plain, loop(B_EULER, hocbf, N, M, x0, 60), hocbf


def _row(res) -> str:
    h = "-" if res.min_barrier is None else f"{res.min_barrier:.3f}"
    return f"{res.status:>10s} {res.T:4d} {h:>8s}"


def main() -> None:
    """Print both tables."""
    print("relaxed decay rate (x0 = [-1, 2], gamma = 0.1, M = N): status, steps, min h")
    for N, (plain, relaxed) in relaxed_table().items():
        print(f"  N={N}: plain {_row(plain)}   relaxed {_row(relaxed)}")
    plain, high, bar = relative_degree_two()
    psi = bar.psi_values(A, B_EULER, high.states[: high.T + 1])
    print("relative degree 2 (x0 = [-1.5, 1], N = 10, M = 1): status, steps, min h")
    print(f"  plain DCBF       {_row(plain)}")
    print(f"  higher-order     {_row(high)}   (min psi_1 = {psi[:, 1].min():.3g})")


if __name__ == "__main__":
    main()
