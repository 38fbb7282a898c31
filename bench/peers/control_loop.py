"""The td-ndo loop in python-control: an ``interconnect`` of nonlinear I/O systems.

python-control's building blocks are I/O systems, so each piece is one: the reference filter
``tf2ss([0.005], [1, 0.15, 0.005])``; the tracking differentiator, the plant (with d(t) in its
update function) and the observer as ``nlsys`` with two states each; the tracking errors as
two ``summing_junction``; the gains k1, k2 as a static ``ss`` (D matrix only); the cancellation
term and the actuator limit as static ``nlsys``; the controller sum as a ``summing_junction``.
``interconnect`` wires them by signal name (10 systems, 8 states). The step of 50 is the
exogenous input, as in python-control's own step responses.

``input_output_response`` integrates through ``scipy.integrate.solve_ivp`` and reports y1 on
the 0.1 s grid ``T``. The adaptive run is RK45 at rtol 1e-6, atol 1e-8; the fixed-step run
passes the classic RK4 written as a scipy ``OdeSolver`` (``bench/peers/_fixed_rk4.py``) as
``solve_ivp_method``, with ``first_step = 1e-3``.

Run with the peers' interpreter: ``bench/.venv-peers/bin/python bench/peers/control_loop.py``.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
from _common import main, tdndo  # first: puts the repository on sys.path
from _fixed_rk4 import FixedRK4

G, G2, A1, A2, B1, B2 = tdndo.G, tdndo.G2, tdndo.A1, tdndo.A2, tdndo.B1, tdndo.B2


def _td_update(t, x, u, params):
    x1, x2 = x
    acc = -G * G * (A1 * math.asinh(B1 * (x1 - u[0])) + A2 * math.asinh(B2 * x2 / G))
    return [x2, acc]


def _td_output(t, x, u, params):
    x1, x2 = x
    acc = -G * G * (A1 * math.asinh(B1 * (x1 - u[0])) + A2 * math.asinh(B2 * x2 / G))
    return [x1, x2, acc]


def _plant_update(t, x, u, params):
    y1, y2 = x
    d = 0.02 * math.sin(0.04 * t) + 0.04 * math.cos(0.02 * t)
    return [y2, -0.5 * math.sin(y1) - 0.2 * y2 + u[0] + d]


def _ndo_update(t, x, u, params):
    zh, dh = x
    y1, y2, uu = u
    return [-0.5 * math.sin(y1) - 0.2 * y2 + uu + dh,
            -G2 * G2 * (A1 * math.asinh(B1 * (zh - y2)) + A2 * math.asinh(B2 * dh / G2))]


def build() -> ct.InterconnectedSystem:
    """The interconnected closed loop: input ``r_cmd``, output ``y1``."""
    ref = ct.tf2ss([0.005], [1.0, 0.15, 0.005], inputs="r_cmd", outputs="r", name="ref")
    td = ct.nlsys(_td_update, _td_output, inputs=["r"], outputs=["x1", "x2", "x2dot"],
                  states=["td_x1", "td_x2"], name="td")
    plant = ct.nlsys(_plant_update, lambda t, x, u, p: x, inputs=["u"],
                     outputs=["y1", "y2"], states=["y1", "y2"], name="plant")
    ndo = ct.nlsys(_ndo_update, lambda t, x, u, p: x[1:2], inputs=["y1", "y2", "u"],
                   outputs=["dhat"], states=["zhat", "dhat"], name="ndo")
    e1 = ct.summing_junction(inputs=["x1", "-y1"], output="e1", name="e1")
    e2 = ct.summing_junction(inputs=["x2", "-y2"], output="e2", name="e2")
    fb = ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[tdndo.K1, tdndo.K2]],
               inputs=["e1", "e2"], outputs=["v"], name="fb")
    cancel = ct.nlsys(None, lambda t, x, u, p: [0.5 * math.sin(u[0]) + 0.2 * u[1]],
                      inputs=["y1", "y2"], outputs=["c"], name="cancel")
    u_sum = ct.summing_junction(inputs=["v", "x2dot", "c", "-dhat"], output="u_raw",
                                name="u_sum")
    sat = ct.nlsys(None, lambda t, x, u, p: np.clip(u, tdndo.U_MIN, tdndo.U_MAX),
                   inputs=["u_raw"], outputs=["u"], name="sat")
    return ct.interconnect([ref, td, plant, ndo, e1, e2, fb, cancel, u_sum, sat],
                           inputs=["r_cmd"], outputs=["y1"], name="td_ndo_loop")


def run(method: str, t_end: float) -> tuple[np.ndarray, np.ndarray, int | None]:
    """Build and simulate; y1 on the 0.1 s grid."""
    sys_ = build()
    T = tdndo.log_grid(t_end)
    if method == "rk4":
        kw = {"solve_ivp_method": FixedRK4, "solve_ivp_kwargs": {"first_step": tdndo.DT}}
    else:
        kw = {"solve_ivp_method": "RK45",
              "solve_ivp_kwargs": {"rtol": tdndo.RTOL, "atol": tdndo.ATOL}}
    resp = ct.input_output_response(sys_, T, U=tdndo.STEP, X0=np.zeros(8), **kw)
    return np.asarray(resp.time), np.asarray(resp.outputs).reshape(-1), None


if __name__ == "__main__":
    raise SystemExit(main("python-control", ct.__version__, run,
                          notes="interconnect of nlsys / ss / summing_junction; solve_ivp "
                                "with a fixed-step RK4 OdeSolver / RK45"))
