"""The td-ndo loop in SimuPy, wired from SimuPy systems in a ``BlockDiagram``.

Systems (21, as in ``diagrams/bench/td_ndo_loop.toml``): the step and d(t) as memoryless
``SystemFromCallable`` of t; the reference filter as an ``LTISystem(A, B, C)`` in controllable
canonical form (SimuPy has no transfer-function constructor); six integrators as
``LTISystem([[0]], [[1]], [[1]])``; the nonlinear pieces (TD acceleration, drift f, observer
update, cancellation) and the actuator limit as ``SystemFromCallable``; sums and gains as
static ``LTISystem(K)``.

SimuPy 1.1.2 (its latest release, 2022) uses ``np.Inf`` and ``np.float_``, which numpy 2
removed, so it runs in its own environment (``bench/.venv-simupy``: numpy 1.26, scipy 1.13;
``bench/peers/requirements-simupy.txt``). Solvers: its default ``scipy.integrate.ode``
``dopri5`` at rtol 1e-6, atol 1e-8 recording every step (adaptive), and classic RK4 at
dt = 1e-3 through the same ``ode``-style interface (``_fixed_rk4.FixedRK4Ode``). Both record
every step: SimuPy's other output mode ("meshed", a list of times) stops after the first
interval in 1.1.2, and its result arrays grow by at most 128 rows at a time, a cost its users
pay on long fixed-step runs.

Run: ``bench/.venv-simupy/bin/python bench/peers/simupy_loop.py --method rk4``.
"""

from __future__ import annotations

import math
from importlib import metadata

import numpy as np
from _common import main, tdndo  # first: puts the repository on sys.path
from _fixed_rk4 import FixedRK4Ode
from simupy.block_diagram import BlockDiagram
from simupy.systems import LTISystem, SystemFromCallable

G, G2, A1, A2, B1, B2 = tdndo.G, tdndo.G2, tdndo.A1, tdndo.A2, tdndo.B1, tdndo.B2


def _integrator() -> LTISystem:
    return LTISystem(np.array([[0.0]]), np.array([[1.0]]), np.array([[1.0]]))


def build() -> tuple[BlockDiagram, int]:
    """The block diagram and the index of y1 in its output vector."""
    asinh, sin = math.asinh, math.sin
    cmd = SystemFromCallable(lambda t: np.array([tdndo.STEP]), 0, 1)
    ref = LTISystem(np.array([[0.0, 1.0], [-tdndo.WN2, -tdndo.ZETA2]]), np.array([[0.0], [1.0]]),
                    np.array([[tdndo.WN2, 0.0]]))
    td_x1, td_x2 = _integrator(), _integrator()
    td_acc = SystemFromCallable(lambda t, u: np.array([-G * G * (
        A1 * asinh(B1 * (u[0] - u[2])) + A2 * asinh(B2 * u[1] / G))]), 3, 1)
    dist = SystemFromCallable(
        lambda t: np.array([0.02 * sin(0.04 * t) + 0.04 * math.cos(0.02 * t)]), 0, 1)
    drift = SystemFromCallable(
        lambda t, u: np.array([-0.5 * sin(u[0]) - 0.2 * u[1] + u[2]]), 3, 1)
    plant_acc = LTISystem(np.array([[1.0, 1.0]]))
    y1, y2 = _integrator(), _integrator()
    ndo_z = LTISystem(np.array([[1.0, 1.0]]))
    zhat, dhat = _integrator(), _integrator()
    ndo_d = SystemFromCallable(lambda t, u: np.array([-G2 * G2 * (
        A1 * asinh(B1 * (u[0] - u[1])) + A2 * asinh(B2 * u[2] / G2))]), 3, 1)
    e1, e2 = LTISystem(np.array([[1.0, -1.0]])), LTISystem(np.array([[1.0, -1.0]]))
    k1, k2 = LTISystem(np.array([[tdndo.K1]])), LTISystem(np.array([[tdndo.K2]]))
    cancel = SystemFromCallable(lambda t, u: np.array([0.5 * sin(u[0]) + 0.2 * u[1]]), 2, 1)
    u_sum = LTISystem(np.array([[1.0, 1.0, 1.0, 1.0, -1.0]]))
    sat = SystemFromCallable(lambda t, u: np.clip(u, tdndo.U_MIN, tdndo.U_MAX), 1, 1)

    # SimuPy evaluates memoryless systems in the reverse order of addition and does not sort
    # them, so (as its users must) they are added consumers first: evaluated, the order is
    # cmd, dist, td_acc, e1, e2, k1, k2, cancel, u_sum, sat, drift, plant_acc, ndo_z, ndo_d.
    stateful = [ref, td_x1, td_x2, y1, y2, zhat, dhat]
    memoryless = [cmd, dist, td_acc, e1, e2, k1, k2, cancel, u_sum, sat, drift, plant_acc,
                  ndo_z, ndo_d]
    systems = stateful + memoryless[::-1]
    bd = BlockDiagram(*systems)
    wires = [  # (source, destination, destination input index)
        (cmd, ref, 0), (td_x2, td_x1, 0), (td_acc, td_x2, 0),
        (td_x1, td_acc, 0), (td_x2, td_acc, 1), (ref, td_acc, 2),
        (y1, drift, 0), (y2, drift, 1), (sat, drift, 2),
        (drift, plant_acc, 0), (dist, plant_acc, 1), (plant_acc, y2, 0), (y2, y1, 0),
        (drift, ndo_z, 0), (dhat, ndo_z, 1), (ndo_z, zhat, 0),
        (zhat, ndo_d, 0), (y2, ndo_d, 1), (dhat, ndo_d, 2), (ndo_d, dhat, 0),
        (td_x1, e1, 0), (y1, e1, 1), (td_x2, e2, 0), (y2, e2, 1),
        (e1, k1, 0), (e2, k2, 0), (y1, cancel, 0), (y2, cancel, 1),
        (k1, u_sum, 0), (k2, u_sum, 1), (td_acc, u_sum, 2), (cancel, u_sum, 3),
        (dhat, u_sum, 4), (u_sum, sat, 0),
    ]
    for src, dst, k in wires:
        bd.connect(src, dst, inputs=[k])
    y1_index = int(bd.cum_outputs[systems.index(y1)])
    return bd, y1_index


def run(method: str, t_end: float) -> tuple[np.ndarray, np.ndarray, int | None]:
    """Build and simulate; y1 from the result's output columns."""
    bd, iy1 = build()
    if method == "rk4":
        res = bd.simulate(t_end, integrator_class=FixedRK4Ode,
                          integrator_options={"dt": tdndo.DT})
    else:
        res = bd.simulate(t_end, integrator_options={
            "name": "dopri5", "rtol": tdndo.RTOL, "atol": tdndo.ATOL, "nsteps": 10**7,
            "max_step": 0.0})
    return np.asarray(res.t), np.asarray(res.y)[:, iy1], None


if __name__ == "__main__":
    raise SystemExit(main("SimuPy", metadata.version("simupy"), run,
                          notes="own venv (numpy<2); ode dopri5 / RK4 via the ode interface"))
