"""The paper's double integrator past two circular obstacles (nonlinear CBFs)
==========================================================================

A scenario file for ``chmpc``: ``scenario()`` returns the problem, so that::

    chmpc simulate examples/double_integrator_obstacles.py
    chmpc analyze examples/double_integrator_obstacles.py -N 10 -M 3

run it, and ``python examples/double_integrator_obstacles.py [--out DIR]`` simulates the
closed loop for three constraint horizons, writes ``double_integrator_obstacles.png`` to DIR
(default ``examples/out/``) and prints a summary.

The dynamics are linear (the exact zero-order hold of Section IV of the paper, dt = 0.2 s,
state ``[px, py, vx, vy]``, input ``[ax, ay]``, ``|a| <= 2`` per axis, ``|vx| + |vy| <= 2`` on
the constraint horizon), but a circular obstacle ``h(x) = (px - cx)^2 + (py - cy)^2 - r^2`` is
a nonlinear CBF, so the problem is an NLP (CasADi + IPOPT).  The obstacles, the start, the
weights (Q = diag(1, 1, 0.5, 0.5), R = I) and gamma = 0.3 were chosen by chmpc: the straight
line from the start to the origin runs through both obstacles.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from chmpc import InputBox, QuadraticCost, StatePolytope, double_integrator
from chmpc.nonlinear import NonlinearCBF, NonlinearConstraints, NonlinearProblem, NonlinearSystem
from chmpc.scenarios.python_scenario import PythonScenario

# The folder of this file (the docs' gallery runs the script there, without __file__).
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()

OBSTACLES = (((-2.2, 0.25), 0.6), ((-0.9, -0.45), 0.45))
"""(centre, radius) of each obstacle in the (px, py) plane."""
GAMMA = 0.3
X0 = (-3.5, 0.1, 0.0, 0.0)


def scenario() -> PythonScenario:
    """The double integrator with two circular obstacles, N = 20, M = 5."""
    system = NonlinearSystem.linear(double_integrator(2, dt=0.2))
    speed = StatePolytope(
        [[0, 0, 1, 1], [0, 0, 1, -1], [0, 0, -1, 1], [0, 0, -1, -1]], [2, 2, 2, 2], name="velocity"
    )
    obstacles = [
        NonlinearCBF.circle(c, r, GAMMA, n_x=4, name=f"obstacle{i + 1}")
        for i, (c, r) in enumerate(OBSTACLES)
    ]
    cons = NonlinearConstraints(
        inputs=InputBox([-2.0, -2.0], [2.0, 2.0]), state_polytopes=[speed], barriers=obstacles
    )
    problem = NonlinearProblem(system, QuadraticCost([1, 1, 0.5, 0.5], [1, 1]), cons, N=20, M=5)
    return PythonScenario(
        name="double_integrator_obstacles",
        description="double integrator past two circular obstacles (nonlinear CBFs, gamma 0.3)",
        problem=problem,
        x0=np.array(X0),
        max_steps=400,
        on_infeasible="raise",
        state_names=("px", "py", "vx", "vy"),
        input_names=("ax", "ay"),
        extras={"obstacles": OBSTACLES},
    )


def figure(results, labels, obstacles, path: Path, title: str) -> Path:
    """Paths in the plane with the obstacles, the inputs and the barrier values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), layout="constrained")
    ax = axes[0]
    for c, r in obstacles:
        ax.add_patch(Circle(c, r, color="#e06666", alpha=0.45, lw=0))
        ax.add_patch(Circle(c, r, fill=False, color="#990000", lw=1.0))
    styles = ["-", "--", ":", "-."]
    for i, (res, lab) in enumerate(zip(results, labels, strict=True)):
        (line,) = ax.plot(res.states[:, 0], res.states[:, 1], styles[i % 4], lw=1.8, label=lab)
        ax.plot(*res.states[0, :2], "o", color=line.get_color(), mfc="none", ms=8)
        ax.plot(*res.states[-1, :2], "x", color=line.get_color(), ms=8, mew=2)
    ax.plot(0, 0, "k*", ms=10, label="goal")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("px")
    ax.set_ylabel("py")
    ax.set_title("closed-loop paths")
    ax.legend(fontsize=8)
    main = results[len(results) // 2]
    for j in range(main.inputs.shape[1]):
        axes[1].step(np.arange(main.T), main.inputs[:, j], where="post", label=f"u{j + 1}")
    axes[1].set_xlabel("step k")
    axes[1].set_title(f"inputs ({labels[len(results) // 2]})")
    axes[1].legend(fontsize=8)
    for i, (res, lab) in enumerate(zip(results, labels, strict=True)):
        axes[2].plot(res.barrier_values.min(axis=1), styles[i % 4], label=lab)
    axes[2].axhline(0.0, color="k", lw=0.8)
    axes[2].set_yscale("symlog", linthresh=1e-2)
    axes[2].set_xlabel("step k")
    axes[2].set_title("min_j h_j(x(k)) (>= 0: outside every obstacle)")
    axes[2].legend(fontsize=8)
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path  # the figure stays open: a notebook or the docs' gallery shows it


def main(argv=None) -> None:
    p = argparse.ArgumentParser(
        description="The paper's double integrator past two circular obstacles (nonlinear CBFs)"
    )
    p.add_argument("--out", default=str(HERE / "out"))
    args = p.parse_args(argv)
    sc = scenario()
    Ms = (1, 5, 20)
    results = [sc.simulate(M=M) for M in Ms]
    labels = [f"N=20 M={M}" for M in Ms]
    path = figure(
        results,
        labels,
        OBSTACLES,
        Path(args.out) / "double_integrator_obstacles.png",
        "double integrator past two circular obstacles: NMPC-CBF (CasADi + IPOPT)",
    )
    for res, lab in zip(results, labels, strict=True):
        print(
            f"{lab:10s} status {res.status:9s} T = {res.T:3d}  J = {res.J:9.4f}"
            f"  V_N(x0) = {res.open_loop_value:9.4f}  min h = {res.min_barrier:.4f}"
            f"  max velocity violation = {res.max_state_violation:.3g}"
            f"  median solve {res.solve_time_median * 1e3:.2f} ms"
            f" ({int(np.median(res.iterations))} IPOPT iterations)"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
