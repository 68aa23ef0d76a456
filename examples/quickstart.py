"""Quick start: the README example
================================

A constraint-horizon MPC on the paper's double integrator (Section IV): the closed loop, its
certificates, and the figures that ``loop.plot()`` and ``cert.plot()`` draw.
"""

from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    QuadraticCost,
    StatePolytope,
    double_integrator,
    simulate,
)
from chmpc.certificates.analysis import analyze

system = double_integrator(2, dt=0.3)  # x = [px, py, vx, vy], u = [ax, ay]
cost = QuadraticCost(Q=[10, 10, 1, 1], R=[1, 1])  # l(x, u) = x'Qx + u'Ru
speed = StatePolytope(
    H=[[0, 0, 1, 1], [0, 0, 1, -1], [0, 0, -1, 1], [0, 0, -1, -1]], h=[2, 2, 2, 2]
)
h1 = AffineCBF(c=[5 / 9, 1, 0, 0], d=0.5 / 9, gamma=0.8, name="h1")
h2 = AffineCBF(c=[1, -1, 0, 0], d=1.6, gamma=0.8, name="h2")
cons = Constraints(inputs=InputBox([-2, -2], [2, 2]), state_polytopes=[speed], barriers=[h1, h2])

mpc = ConstraintHorizonMPC(system, cost, cons, N=20, M=10)  # CBFs on x(1..10) only
loop = simulate(mpc, x0=[-0.8, 0.6, -0.45, 0.65])  # ClosedLoopResult: J, states, status, ...
cert = analyze(mpc, loop)  # Certificate: beta, alpha, bound, ...
print(loop.J, cert.alpha, cert.bound)  # 58.21..., 0.859..., 67.73...

# %%
# The closed loop: the path in the plane (the unsafe set shaded when a scenario is given, as
# ``loop.plot(scenario)``), the inputs and the barrier values ``h(x(k))``.
fig = loop.plot()

# %%
# The certificates: the largest beta-matrix entry per step against ``beta*(M')``, the decrease
# of ``V_N`` per step against ``alpha l``, and J with every bound.
fig = cert.plot()
