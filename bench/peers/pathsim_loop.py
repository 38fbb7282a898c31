"""The td-ndo loop in PathSim, wired from PathSim's own blocks.

Blocks (21, as in ``diagrams/bench/td_ndo_loop.toml``): ``StepSource`` (50 at t = 0),
``TransferFunctionNumDen`` (reference filter), six ``Integrator`` (TD x1, x2; plant y1, y2;
observer zhat, dhat), ``Function`` blocks for the nonlinear pieces (TD acceleration, known
drift f, observer update, cancellation term), ``Source`` for d(t), ``Adder`` for the sums,
``Amplifier`` for the gains k1, k2, ``Clip`` for the actuator limits, and a ``Scope`` on y1
(sampled every 0.1 s with RK4, at every accepted step with the adaptive solver).

Solvers: ``RK4`` at dt = 1e-3 (fixed), ``RKDP54`` (Dormand-Prince 5(4), the RK45 of scipy) at
``tolerance_lte_rel = 1e-6``, ``tolerance_lte_abs = 1e-8`` (adaptive).

Run with the peers' interpreter: ``bench/.venv-peers/bin/python bench/peers/pathsim_loop.py
--method rk4``.
"""

from __future__ import annotations

import math

import numpy as np
import pathsim
from _common import main, tdndo  # first: puts the repository on sys.path
from pathsim import Connection, Simulation
from pathsim.blocks import (
    Adder,
    Amplifier,
    Clip,
    Function,
    Integrator,
    Scope,
    Source,
    StepSource,
    TransferFunctionNumDen,
)
from pathsim.solvers import RK4, RKDP54

G, G2, A1, A2, B1, B2 = tdndo.G, tdndo.G2, tdndo.A1, tdndo.A2, tdndo.B1, tdndo.B2


def build(method: str) -> tuple[Simulation, Scope]:
    """The diagram as a PathSim ``Simulation`` with the solver of ``method``."""
    asinh, sin = math.asinh, math.sin
    cmd = StepSource(amplitude=tdndo.STEP, tau=0.0)
    ref = TransferFunctionNumDen(Num=[0.005], Den=[1.0, 0.15, 0.005])
    td_x1, td_x2 = Integrator(0.0), Integrator(0.0)
    td_acc = Function(lambda x1, x2, r: -G * G * (A1 * asinh(B1 * (x1 - r))
                                                 + A2 * asinh(B2 * x2 / G)))
    dist = Source(lambda t: 0.02 * sin(0.04 * t) + 0.04 * math.cos(0.02 * t))
    drift = Function(lambda y1, y2, u: -0.5 * sin(y1) - 0.2 * y2 + u)
    plant_acc = Adder("++")
    y1, y2 = Integrator(0.0), Integrator(0.0)
    ndo_z = Adder("++")
    zhat, dhat = Integrator(0.0), Integrator(0.0)
    ndo_d = Function(lambda zh, y2_, dh: -G2 * G2 * (A1 * asinh(B1 * (zh - y2_))
                                                    + A2 * asinh(B2 * dh / G2)))
    e1, e2 = Adder("+-"), Adder("+-")
    k1, k2 = Amplifier(tdndo.K1), Amplifier(tdndo.K2)
    cancel = Function(lambda y1_, y2_: 0.5 * sin(y1_) + 0.2 * y2_)
    u_sum = Adder("++++-")
    sat = Clip(tdndo.U_MIN, tdndo.U_MAX)
    # RK4 steps land on the 0.1 s log grid anyway, so the scope samples there; an adaptive run
    # records every accepted step instead, because a sampling schedule would force the
    # adaptive solver to stop at each sample time (it took 30 % longer that way).
    scope = Scope(sampling_period=tdndo.LOG_DT) if method == "rk4" else Scope()
    blocks = [cmd, ref, td_x1, td_x2, td_acc, dist, drift, plant_acc, y1, y2, ndo_z, zhat,
              ndo_d, dhat, e1, e2, k1, k2, cancel, u_sum, sat, scope]
    # One Connection per source port, fanning out to every destination (PathSim's way).
    connections = [
        Connection(cmd[0], ref[0]),
        Connection(ref[0], td_acc[2]),
        Connection(td_x1[0], td_acc[0], e1[0]),
        Connection(td_x2[0], td_x1[0], td_acc[1], e2[0]),
        Connection(td_acc[0], td_x2[0], u_sum[2]),
        Connection(y1[0], drift[0], e1[1], cancel[0], scope[0]),
        Connection(y2[0], y1[0], drift[1], ndo_d[1], e2[1], cancel[1]),
        Connection(sat[0], drift[2]),
        Connection(drift[0], plant_acc[0], ndo_z[0]),
        Connection(dist[0], plant_acc[1]),
        Connection(plant_acc[0], y2[0]),
        Connection(dhat[0], ndo_z[1], ndo_d[2], u_sum[4]),
        Connection(ndo_z[0], zhat[0]),
        Connection(zhat[0], ndo_d[0]),
        Connection(ndo_d[0], dhat[0]),
        Connection(e1[0], k1[0]),
        Connection(e2[0], k2[0]),
        Connection(k1[0], u_sum[0]),
        Connection(k2[0], u_sum[1]),
        Connection(cancel[0], u_sum[3]),
        Connection(u_sum[0], sat[0]),
    ]
    if method == "rk4":
        sim = Simulation(blocks, connections, dt=tdndo.DT, Solver=RK4, log=False)
    else:
        sim = Simulation(blocks, connections, dt=tdndo.DT, Solver=RKDP54, log=False,
                         tolerance_lte_rel=tdndo.RTOL, tolerance_lte_abs=tdndo.ATOL)
    return sim, scope


def run(method: str, t_end: float) -> tuple[np.ndarray, np.ndarray, int | None]:
    """Build and simulate; y1 as recorded by the scope."""
    sim, scope = build(method)
    sim.run(t_end, adaptive=(method != "rk4"))
    t, data = scope.read()
    return np.asarray(t), np.asarray(data)[0], None


if __name__ == "__main__":
    raise SystemExit(main("PathSim", pathsim.__version__, run,
                          notes="Scope on y1; solvers RK4 / RKDP54"))
