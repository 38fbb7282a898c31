"""Operating points: a success only below the residual tolerance, params=, dx0; against
python-control's find_operating_point on its cruise-control example."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.library import LTI
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

# -- examples/cruise-control.py: the vehicle, as a python-control system and as a block -------
CRUISE_DEFAULTS = {"m": 1600.0, "g": 9.8, "Cr": 0.01, "Cd": 0.32, "rho": 1.3, "A": 2.4,
                   "Tm": 190.0, "omega_m": 420.0, "beta": 0.4}
ALPHA = (40.0, 25.0, 16.0, 12.0, 10.0)  # gear ratio / wheel radius
CRUISE_PARAMS = ParamLayout(m=1, g=1, Cr=1, Cd=1, rho=1, A=1, Tm=1, omega_m=1, beta=1, alpha=5)
P_M, P_G, P_CR, P_CD, P_RHO, P_A, P_TM, P_WM, P_BETA, P_ALPHA = CRUISE_PARAMS.offsets()


def acceleration(v, throttle, gear, theta, m, g, Cr, Cd, rho, A, Tm, omega_m, beta, alpha):
    """The example's vehicle_update and motor_torque, one formula."""
    throttle = min(max(throttle, 0.0), 1.0)
    a = alpha[int(gear) - 1]
    omega = a * v
    torque = max(Tm * (1.0 - beta * (omega / omega_m - 1.0) ** 2), 0.0)
    F = a * torque * throttle
    Fd = m * g * math.sin(theta) + m * g * Cr * math.copysign(1.0, v) \
        + 0.5 * rho * Cd * A * abs(v) * v
    return (F - Fd) / m


def vehicle_control() -> control.NonlinearIOSystem:
    def update(t, x, u, params):
        p = {**CRUISE_DEFAULTS, **params}
        return [acceleration(x[0], u[0], u[1], u[2], alpha=ALPHA, **p)]

    return control.nlsys(update, None, inputs=("u", "gear", "theta"), outputs=("v",),
                         states=("v",), name="vehicle", params=dict(CRUISE_DEFAULTS))


class Vehicle(Block):
    """The same vehicle: inputs ``u`` (throttle), ``gear``, ``theta``; state and output v."""

    param_layout = CRUISE_PARAMS

    def __init__(self):
        super().__init__(inputs={"u": Port(()), "gear": Port(()), "theta": Port(())},
                         outputs={"v": Port((), reads=())}, n_states=1, x0=[20.0],
                         params={**CRUISE_DEFAULTS, "alpha": list(ALPHA)})

    @staticmethod
    def outputs(t, x, u, p):
        return x

    @staticmethod
    def derivatives(t, x, u, p):
        return np.array([acceleration(x[0], u[0], u[1], u[2], p[P_M], p[P_G], p[P_CR],
                                      p[P_CD], p[P_RHO], p[P_A], p[P_TM], p[P_WM], p[P_BETA],
                                      p[P_ALPHA:P_ALPHA + 5])])


def vehicle_diagram() -> bs.Diagram:
    d = bs.Diagram("cruise")
    d.add("vehicle", Vehicle())
    for name in ("u", "gear", "theta"):
        d.expose_input(name, f"vehicle.{name}")
    return d


@pytest.mark.parametrize("mass", [1000.0, 2000.0])
def test_cruise_trim_with_params_equals_python_control(mass):
    ref = control.find_operating_point(vehicle_control(), [20.0], [0.5, 4.0, 0.0],
                                       params={"m": mass}, iu=[1, 2], ix=[0],
                                       return_result=True)
    op = bs.find_operating_point(vehicle_diagram(), x0=np.array([20.0]),
                                 inputs=["u", "gear", "theta"], u0=[0.5, 4.0, 0.0],
                                 fixed_inputs=[1, 2], fixed_states=[0],
                                 params={"vehicle.m": mass})
    assert op.success and op.residual < 1e-12, op
    np.testing.assert_allclose(op.u, ref.inputs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(op.x, ref.states, rtol=0, atol=1e-10)
    # The point remembers where it was found: linearize takes it whole.
    lin = bs.linearize(vehicle_diagram(), op, inputs=["u"], outputs=["vehicle.v"])
    ref_lin = control.linearize(vehicle_control(), ref.states, ref.inputs,
                                params={"m": mass})
    np.testing.assert_allclose(lin.A, ref_lin.A, rtol=1e-6)
    np.testing.assert_allclose(lin.B[:, 0], np.asarray(ref_lin.B)[:, 0], rtol=1e-6)


def test_trim_params_change_the_answer():
    kw = dict(x0=np.array([20.0]), inputs=["u", "gear", "theta"], u0=[0.5, 4.0, 0.0],
              fixed_inputs=[1, 2], fixed_states=[0])
    light = bs.find_operating_point(vehicle_diagram(), params={"vehicle.m": 1000.0}, **kw)
    heavy = bs.find_operating_point(vehicle_diagram(), params={"vehicle.m": 3000.0}, **kw)
    assert light.success and heavy.success and heavy.u[0] > light.u[0]
    assert heavy.params == {"vehicle.m": 3000.0}
    with pytest.raises(bs.DiagramError, match="vehicle.mass"):
        bs.find_operating_point(vehicle_diagram(), params={"vehicle.mass": 1.0}, **kw)


def test_trim_with_a_derivative_target_a_steady_acceleration():
    op = bs.find_operating_point(vehicle_diagram(), x0=np.array([20.0]),
                                 inputs=["u", "gear", "theta"], u0=[0.5, 4.0, 0.0],
                                 fixed_inputs=[1, 2], fixed_states=[0], dx0=[0.3])
    assert op.success
    assert op.dx[0] == pytest.approx(0.3, abs=1e-10)
    steady = bs.find_operating_point(vehicle_diagram(), x0=np.array([20.0]),
                                     inputs=["u", "gear", "theta"], u0=[0.5, 4.0, 0.0],
                                     fixed_inputs=[1, 2], fixed_states=[0])
    assert op.u[0] > steady.u[0]
    with pytest.raises(bs.DiagramError, match="dx0 has 2 elements"):
        bs.find_operating_point(vehicle_diagram(), dx0=[0.0, 1.0])


def unobservable() -> bs.Diagram:
    """iosys_test.py's unobservable system: x' = [[-1, 1], [0, -2]] x + [0, 1] u, y = 0."""
    d = bs.Diagram("unobservable")
    d.add("sys", LTI(A=[[-1.0, 1.0], [0.0, -2.0]], B=[[0.0], [1.0]], C=[[0.0, 0.0]],
                     D=[[0.0]]))
    d.expose_input("u", "sys.u")
    return d


def test_impossible_operating_point_is_no_success():
    ref = control.find_operating_point(control.ss([[-1, 1], [0, -2]], [[0], [1]], [[0, 0]],
                                                  [[0]]), [0, 0], [0], y0=[1],
                                       return_result=True)
    assert not ref.result.success  # python-control's own expectation
    op = bs.find_operating_point(unobservable(), x0=np.zeros(2), inputs=["u"], u0=[0.0],
                                 outputs=["sys.y"], y0=[1.0])
    assert not op.success
    assert op.residual == pytest.approx(1.0, abs=1e-9)
    assert op.worst[0] == ("sys.y - y0", pytest.approx(-1.0, abs=1e-9))
    assert "exceeds the tolerance" in op.message and "NOT converged" in str(op)
    assert "sys.y - y0" in str(op)
    # The tolerance is the caller's: a loose one accepts the same point.
    loose = bs.find_operating_point(unobservable(), x0=np.zeros(2), inputs=["u"], u0=[0.0],
                                    outputs=["sys.y"], y0=[1.0], residual_tol=2.0)
    assert loose.success and loose.tol == 2.0


def test_possible_operating_point_of_the_same_system():
    # Without the output target the equilibrium x = 0 (u free: any u with x = -A^-1 B u).
    op = bs.find_operating_point(unobservable(), x0=np.array([0.3, -0.2]), inputs=["u"],
                                 u0=[0.5], fixed_inputs=[0])
    assert op.success and op.residual < 1e-12
    np.testing.assert_allclose(op.x, [0.25, 0.25], atol=1e-12)  # x2 = u/2, x1 = x2
