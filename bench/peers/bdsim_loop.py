"""The td-ndo loop in bdsim, wired from bdsim's own blocks.

Blocks (22, the 21 of ``diagrams/bench/td_ndo_loop.toml`` plus a ``TIME`` source that feeds
d(t), since bdsim functions see only their inputs): ``STEP`` (50 at t = 0), ``LTI_SISO``
(reference filter), six ``INTEGRATOR``, ``FUNCTION`` blocks for the nonlinear pieces (TD
acceleration, drift f, d(t), observer update, cancellation), ``SUM``, ``GAIN`` and ``CLIP``.
y1 is recorded with ``watch`` on the 0.1 s output grid (``run(dt=0.1)``).

bdsim integrates through ``scipy.integrate.solve_ivp`` only. The adaptive run is its default
``RK45`` at rtol 1e-6, atol 1e-8; the fixed-step run passes the classic RK4 written as a scipy
``OdeSolver`` (``bench/peers/_fixed_rk4.py``) as ``solver_args={"method": FixedRK4,
"first_step": 1e-3}``, which is how a bdsim user gets RK4. ``max_step`` is lifted from bdsim's
default of T/100 so that the adaptive solver takes the same steps as everyone else's RK45.

Run with the peers' interpreter: ``bench/.venv-peers/bin/python bench/peers/bdsim_loop.py``.
"""

from __future__ import annotations

import math
from importlib import metadata

import bdsim
import numpy as np
from _common import main, tdndo  # first: puts the repository on sys.path
from _fixed_rk4 import FixedRK4

G, G2, A1, A2, B1, B2 = tdndo.G, tdndo.G2, tdndo.A1, tdndo.A2, tdndo.B1, tdndo.B2


def build() -> tuple[object, object, object]:
    """``(sim, bd, y1_block)``: the compiled block diagram."""
    asinh, sin = math.asinh, math.sin
    sim = bdsim.BDSim(banner=False, toolboxes=False, sysargs=False, graphics=False, animation=False,
                      progress=False, quiet=True)
    bd = sim.blockdiagram()
    cmd = bd.STEP(T=0.0, off=0.0, on=tdndo.STEP, name="cmd")
    ref = bd.LTI_SISO(N=[0.005], D=[1.0, 0.15, 0.005], name="ref")
    td_x1 = bd.INTEGRATOR(x0=0.0, name="td_x1")
    td_x2 = bd.INTEGRATOR(x0=0.0, name="td_x2")
    td_acc = bd.FUNCTION(lambda x1, x2, r: -G * G * (A1 * asinh(B1 * (x1 - r))
                                                    + A2 * asinh(B2 * x2 / G)),
                         nin=3, name="td_acc")
    clock = bd.TIME(name="clock")
    dist = bd.FUNCTION(lambda t: 0.02 * sin(0.04 * t) + 0.04 * math.cos(0.02 * t),
                       nin=1, name="dist")
    drift = bd.FUNCTION(lambda y1, y2, u: -0.5 * sin(y1) - 0.2 * y2 + u, nin=3, name="drift")
    plant_acc = bd.SUM("++", name="plant_acc")
    y1 = bd.INTEGRATOR(x0=0.0, name="y1")
    y2 = bd.INTEGRATOR(x0=0.0, name="y2")
    ndo_z = bd.SUM("++", name="ndo_z")
    zhat = bd.INTEGRATOR(x0=0.0, name="zhat")
    dhat = bd.INTEGRATOR(x0=0.0, name="dhat")
    ndo_d = bd.FUNCTION(lambda zh, y2_, dh: -G2 * G2 * (A1 * asinh(B1 * (zh - y2_))
                                                       + A2 * asinh(B2 * dh / G2)),
                        nin=3, name="ndo_d")
    e1 = bd.SUM("+-", name="e1")
    e2 = bd.SUM("+-", name="e2")
    k1 = bd.GAIN(tdndo.K1, name="k1")
    k2 = bd.GAIN(tdndo.K2, name="k2")
    cancel = bd.FUNCTION(lambda y1_, y2_: 0.5 * sin(y1_) + 0.2 * y2_, nin=2, name="cancel")
    u_sum = bd.SUM("++++-", name="u_sum")
    sat = bd.CLIP(min=tdndo.U_MIN, max=tdndo.U_MAX, name="sat")

    bd.connect(cmd, ref)
    bd.connect(ref, td_acc[2])
    bd.connect(td_x1, td_acc[0], e1[0])
    bd.connect(td_x2, td_x1, td_acc[1], e2[0])
    bd.connect(td_acc, td_x2, u_sum[2])
    bd.connect(clock, dist)
    bd.connect(y1, drift[0], e1[1], cancel[0])
    bd.connect(y2, y1, drift[1], ndo_d[1], e2[1], cancel[1])
    bd.connect(sat, drift[2])
    bd.connect(drift, plant_acc[0], ndo_z[0])
    bd.connect(dist, plant_acc[1])
    bd.connect(plant_acc, y2)
    bd.connect(dhat, ndo_z[1], ndo_d[2], u_sum[4])
    bd.connect(ndo_z, zhat)
    bd.connect(zhat, ndo_d[0])
    bd.connect(ndo_d, dhat)
    bd.connect(e1, k1)
    bd.connect(e2, k2)
    bd.connect(k1, u_sum[0])
    bd.connect(k2, u_sum[1])
    bd.connect(cancel, u_sum[3])
    bd.connect(u_sum, sat)
    bd.compile(report=False, verbose=False)
    return sim, bd, y1


def run(method: str, t_end: float) -> tuple[np.ndarray, np.ndarray, int | None]:
    """Build and simulate; y1 from the watch list on the 0.1 s grid."""
    sim, bd, y1 = build()
    if method == "rk4":
        args = {"method": FixedRK4, "first_step": tdndo.DT}
    else:
        args = {"method": "RK45", "rtol": tdndo.RTOL, "atol": tdndo.ATOL}
    out = sim.run(bd, T=t_end, dt=tdndo.LOG_DT, max_step=math.inf, solver_args=args,
                  watch=[y1])
    n_rhs = int(out.stats.ydot_calls) if hasattr(out, "stats") else None
    return np.asarray(out.t), np.asarray(out.y, dtype=float)[:, 0], n_rhs


if __name__ == "__main__":
    raise SystemExit(main("bdsim", metadata.version("bdsim"), run,
                          notes="library blocks (FUNCTION per nonlinear piece); solve_ivp "
                                "with a fixed-step RK4 OdeSolver / RK45"))
