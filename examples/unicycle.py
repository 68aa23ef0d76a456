"""A unicycle past two circular obstacles (nonlinear dynamics and CBFs)
====================================================================

A scenario file for ``chmpc``: ``scenario()`` returns the problem, so that::

    chmpc simulate examples/unicycle.py
    chmpc analyze examples/unicycle.py -N 10 -M 3

run it, and ``python examples/unicycle.py [--out DIR]`` simulates the closed loop for three
constraint horizons, writes ``unicycle.png`` to DIR (default ``examples/out/``) and prints a
summary.

Model: state ``[px, py, theta]``, input ``[v, omega]``, ``dpx/dt = v cos(theta)``,
``dpy/dt = v sin(theta)``, ``dtheta/dt = omega``, discretised by RK4 with 4 substeps of
``dt/4`` (dt = 0.2 s); ``|v| <= 1``, ``|omega| <= 1.5``.  The goal is the origin of these
coordinates (chmpc steers to the origin; shift the coordinates for another goal).  Cost
``l = px^2 + py^2 + 0.1 v^2 + 0.05 omega^2``: the heading is not penalised, because a
unicycle cannot be brought to a point *and* a heading by smooth feedback (Brockett's
condition), and a finite-horizon MPC that weighs the heading stalls beside the goal.  Even so
the last centimetres are slow (the vehicle creeps sideways), so the scenario stops at
``l <= 1e-5`` (within about 3 mm of the goal) instead of the library default 1e-9.  The
obstacles, weights, gamma = 0.3 and the start were chosen by chmpc: the straight line from
the start to the goal runs through the first obstacle and touches the second.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import casadi as ca
import numpy as np

from chmpc import InputBox, QuadraticCost
from chmpc.nonlinear import NonlinearCBF, NonlinearConstraints, NonlinearProblem, NonlinearSystem
from chmpc.scenarios.python_scenario import PythonScenario

# The folder of this file (the docs' gallery runs the script there, without __file__).
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()

OBSTACLES = (((-2.6, 0.35), 0.55), ((-1.1, -0.45), 0.45))
"""(centre, radius) of each obstacle in the (px, py) plane."""
GAMMA = 0.3
X0 = (-4.2, 0.0, 0.0)
DT = 0.2


def unicycle(x, u):
    """Continuous-time unicycle ``d[px, py, theta]/dt``."""
    return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])


def scenario() -> PythonScenario:
    """The unicycle with two circular obstacles, N = 20, M = 5."""
    system = NonlinearSystem.from_continuous(
        unicycle, DT, n_x=3, n_u=2, integrator="rk4", substeps=4
    )
    obstacles = [
        NonlinearCBF.circle(c, r, GAMMA, n_x=3, name=f"obstacle{i + 1}")
        for i, (c, r) in enumerate(OBSTACLES)
    ]
    cons = NonlinearConstraints(inputs=InputBox([-1.0, -1.5], [1.0, 1.5]), barriers=obstacles)
    problem = NonlinearProblem(system, QuadraticCost([1, 1, 0], [0.1, 0.05]), cons, N=20, M=5)
    return PythonScenario(
        name="unicycle",
        description="unicycle (RK4) to the origin past two circular obstacles (gamma 0.3)",
        problem=problem,
        x0=np.array(X0),
        max_steps=300,
        tol=1e-5,
        on_infeasible="raise",
        state_names=("px", "py", "theta"),
        input_names=("v", "omega"),
        extras={"obstacles": OBSTACLES},
    )


def figure(results, labels, obstacles, path: Path, title: str) -> Path:
    """Paths in the plane (with headings) and obstacles, the inputs and the barrier values."""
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
        X = res.states
        (line,) = ax.plot(X[:, 0], X[:, 1], styles[i % 4], lw=1.8, label=lab)
        every = slice(0, None, 4)
        ax.quiver(
            X[every, 0],
            X[every, 1],
            np.cos(X[every, 2]),
            np.sin(X[every, 2]),
            color=line.get_color(),
            angles="xy",
            scale=30,
            width=0.004,
        )
        ax.plot(*X[0, :2], "o", color=line.get_color(), mfc="none", ms=8)
    ax.plot(0, 0, "k*", ms=10, label="goal")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("px")
    ax.set_ylabel("py")
    ax.set_title("closed-loop paths (arrows: heading)")
    ax.legend(fontsize=8)
    main = results[len(results) // 2]
    for j, nm in enumerate(("v", "omega")):
        axes[1].step(np.arange(main.T), main.inputs[:, j], where="post", label=nm)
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
        description="A unicycle past two circular obstacles (nonlinear dynamics and CBFs)"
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
        Path(args.out) / "unicycle.png",
        "unicycle past two circular obstacles: NMPC-CBF (CasADi + IPOPT, RK4 dynamics)",
    )
    for res, lab in zip(results, labels, strict=True):
        end = res.states[-1]
        print(
            f"{lab:10s} status {res.status:9s} T = {res.T:3d}  J = {res.J:9.4f}"
            f"  V_N(x0) = {res.open_loop_value:9.4f}  min h = {res.min_barrier:.4f}"
            f"  |p(T)| = {np.hypot(end[0], end[1]):.2e}"
            f"  median solve {res.solve_time_median * 1e3:.2f} ms"
            f" ({int(np.median(res.iterations))} IPOPT iterations)"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
