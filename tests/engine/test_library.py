"""Every library block passes the harness, and computes the values it documents."""

from __future__ import annotations

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.expr import ExpressionError
from blocksim.library import (
    LTI,
    Clock,
    Constant,
    Demux,
    Expression,
    Function,
    Gain,
    Integrator,
    Mux,
    Product,
    Saturation,
    Step,
    Sum,
)
from blocksim.testing import check_block, evaluate_block

REF_TF = control.tf([0.005], [1, 0.15, 0.005])
MIMO = dict(A=[[-1.0, 2.0], [0.0, -3.0]], B=[[1.0, 0.0], [0.0, 1.0]],
            C=[[1.0, 1.0], [0.0, 1.0], [1.0, 0.0]], D=[[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]])


def _pendulum_fn(t, x, u, p):
    return [np.sin(x[0]) + u[0], x[1]]


def _pendulum_deriv(t, x, u, p):
    return [x[1], -p[0] * np.sin(x[0]) + u[0]]


# name -> (factory, extra keyword arguments for check_block)
LIBRARY = {
    "Constant-scalar": (lambda: Constant(2.5), {}),
    "Constant-vector": (lambda: Constant([1.0, -2.0, 3.0]), {}),
    "Step-scalar": (lambda: Step(t_step=1.5, initial=-1.0, final=2.0), {}),
    "Step-vector": (lambda: Step(t_step=0.5, initial=0.0, final=[1.0, 2.0]), {}),
    "Clock": (Clock, {}),
    "Sum-scalar": (lambda: Sum("+-"), {}),
    "Sum-vector": (lambda: Sum("+-+", shape=3), {}),
    "Gain-scalar": (lambda: Gain(-2.5), {}),
    "Gain-scalar-on-vector": (lambda: Gain(0.5, shape=4), {}),
    "Gain-elementwise": (lambda: Gain([1.0, -2.0, 3.0]), {}),
    "Gain-matrix": (lambda: Gain([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), {}),
    "Product": (lambda: Product("**"), {}),
    # Keep the divisor away from zero so the quotient is well defined at every sample.
    "Product-quotient": (lambda: Product("*/", shape=2), {"fixed_inputs": {"u2": [2.0, -4.0]}}),
    "Saturation": (lambda: Saturation(-0.5, 0.8), {}),
    "Saturation-vector": (lambda: Saturation([-1.0, -2.0], [1.0, 0.5]), {}),
    "Integrator-scalar": (lambda: Integrator(x0=1.0), {}),
    "Integrator-matrix": (lambda: Integrator(x0=np.arange(6.0).reshape(2, 3)), {}),
    "LTI-siso": (lambda: LTI(REF_TF), {}),
    "LTI-siso-feedthrough": (lambda: LTI(control.tf([2.0, 1.0], [1.0, 3.0])), {}),
    "LTI-mimo": (lambda: LTI(**MIMO), {}),
    "LTI-dy": (lambda: LTI(REF_TF, n_derivatives=1), {}),
    "LTI-ddy": (lambda: LTI(control.tf([1.0], [1.0, 2.0, 3.0, 4.0]), n_derivatives=2), {}),
    "LTI-dy-reads-u": (lambda: LTI(control.tf([1.0], [1.0, 2.0]), n_derivatives=1), {}),
    "Mux": (lambda: Mux([1, 3, 2]), {}),
    "Demux": (lambda: Demux([2, 1, 3]), {}),
    "Function": (lambda: Function(_pendulum_fn, inputs={"u": ()}, outputs={"y": (2,)},
                                  deriv=_pendulum_deriv, n_states=2, params={"g": 9.81}), {}),
    "Function-no-feedthrough": (lambda: Function(lambda t, x, u, p: x, inputs={"u": ()},
                                                 outputs={"y": ()}, deriv=lambda t, x, u, p: u,
                                                 n_states=1, feedthrough=False), {}),
    "Expression-time": (lambda: Expression("0.02*sin(w*t) + 0.04*cos(0.02*t)",
                                           params={"w": 0.04}), {}),
    "Expression-inputs": (lambda: Expression(["u[0]*v", "asinh(b*u[1]) - v", "sign(u[0])"],
                                             inputs={"u": 2, "v": 1}, params={"b": 1.5}), {}),
}


@pytest.mark.parametrize("name", list(LIBRARY))
def test_library_block_passes_harness(name):
    factory, kw = LIBRARY[name]
    report = check_block(factory(), **kw)
    # Every library declaration is exact: no output claims an input it never uses.
    assert report.unused_feedthrough == []


@pytest.mark.parametrize("name", ["Sum-vector", "Gain-scalar-on-vector", "Gain-elementwise",
                                  "Gain-matrix", "Integrator-matrix", "LTI-siso", "LTI-mimo",
                                  "LTI-ddy"])
def test_blocks_with_analytic_jacobians_are_checked(name):
    factory, kw = LIBRARY[name]
    assert check_block(factory(), **kw).jacobian_checked


# -- values ---------------------------------------------------------------------------------
def out(block, **kw):
    return evaluate_block(block, **kw)[0]


def test_constant():
    y = out(Constant([[1.0, 2.0], [3.0, 4.0]]))["y"]
    assert y.shape == (2, 2)
    np.testing.assert_array_equal(y, [[1.0, 2.0], [3.0, 4.0]])
    assert Constant(1.0).output_ports["y"].reads == ()


def test_step_switches_at_t_step_and_declares_a_breakpoint():
    s = Step(t_step=1.5, initial=-1.0, final=2.0)
    assert float(out(s, t=1.4999)["y"]) == -1.0
    assert float(out(s, t=1.5)["y"]) == 2.0
    assert float(out(s, t=9.0)["y"]) == 2.0
    assert tuple(s.breakpoints(s.param_vector())) == (1.5,)
    v = Step(t_step=0.5, initial=0.0, final=[1.0, 2.0])
    np.testing.assert_array_equal(out(v, t=0.0)["y"], [0.0, 0.0])
    np.testing.assert_array_equal(out(v, t=0.6)["y"], [1.0, 2.0])


def test_clock():
    assert float(out(Clock(), t=3.25)["y"]) == 3.25
    assert Clock().output_ports["y"].unit == "s"


def test_sum_signs_and_shape():
    y = out(Sum("+-+", shape=2), u={"u1": [1.0, 2.0], "u2": [10.0, 20.0], "u3": [100.0, 0.5]})
    np.testing.assert_array_equal(y["y"], [91.0, -17.5])
    with pytest.raises(bs.DiagramError, match="signs"):
        Sum("+*")


def test_gain_scalar_vector_matrix():
    assert float(out(Gain(-2.5), u={"u": 2.0})["y"]) == -5.0
    np.testing.assert_array_equal(out(Gain(0.5, shape=3), u={"u": [2.0, 4.0, 6.0]})["y"],
                                  [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(out(Gain([1.0, -2.0, 3.0]), u={"u": [1.0, 1.0, 2.0]})["y"],
                                  [1.0, -2.0, 6.0])
    K = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    g = Gain(K)
    assert g.input_ports["u"].shape == (2,) and g.output_ports["y"].shape == (3,)
    np.testing.assert_array_equal(out(g, u={"u": [1.0, -1.0]})["y"], K @ [1.0, -1.0])
    with pytest.raises(bs.DiagramError, match="shape"):
        Gain(np.ones((2, 2, 2)))


def test_product_and_quotient():
    assert float(out(Product("**"), u={"u1": 3.0, "u2": -2.0})["y"]) == -6.0
    np.testing.assert_allclose(out(Product("*/*", shape=2),
                                   u={"u1": [1.0, 6.0], "u2": [4.0, 3.0], "u3": [2.0, 0.5]})["y"],
                               [0.5, 1.0])
    with pytest.raises(bs.DiagramError, match="ops"):
        Product("+")


def test_saturation():
    s = Saturation(-0.5, 0.8)
    for u, y in [(-3.0, -0.5), (0.1, 0.1), (0.8, 0.8), (5.0, 0.8)]:
        assert float(out(s, u={"u": u})["y"]) == y
    np.testing.assert_array_equal(out(Saturation([-1.0, -2.0], [1.0, 0.5]),
                                      u={"u": [-5.0, 5.0]})["y"], [-1.0, 0.5])
    with pytest.raises(bs.DiagramError, match="exceeds"):
        Saturation(1.0, -1.0)


def test_integrator():
    y, dx = evaluate_block(Integrator(x0=[1.0, 2.0]), x=[3.0, 4.0], u={"u": [0.5, -0.5]})
    np.testing.assert_array_equal(y["y"], [3.0, 4.0])
    np.testing.assert_array_equal(dx, [0.5, -0.5])
    i = Integrator(x0=0.0, shape=3)
    assert i.n_states == 3 and i.output_ports["y"].reads == ()
    np.testing.assert_array_equal(i.x0, np.zeros(3))


def test_lti_siso_matches_state_space_matrices():
    b = LTI(REF_TF)
    ss = control.ss(REF_TF)
    x, u = np.array([0.3, -0.2]), 1.7
    y, dx = evaluate_block(b, x=x, u={"u": u})
    np.testing.assert_allclose(float(y["y"]), (ss.C @ x + ss.D.ravel() * u).item(), rtol=1e-14)
    np.testing.assert_allclose(dx, ss.A @ x + ss.B.ravel() * u, rtol=1e-14)
    assert b.output_ports["y"].reads == ()  # strictly proper: no direct feedthrough
    assert b.input_ports["u"].shape == () and b.output_ports["y"].shape == ()
    fb = LTI(control.tf([2.0, 1.0], [1.0, 3.0]))
    assert fb.output_ports["y"].reads == ("u",)
    # num/den and A, B, C, D give the same block behaviour as the control system.
    b2 = LTI(num=[0.005], den=[1, 0.15, 0.005])
    np.testing.assert_allclose(evaluate_block(b2, x=x, u={"u": u})[1], dx, rtol=1e-14)


def test_lti_mimo_ports_and_values():
    b = LTI(**MIMO)
    assert b.input_ports["u"].shape == (2,) and b.output_ports["y"].shape == (3,)
    assert b.output_ports["y"].reads == ("u",)
    x, u = np.array([1.0, -2.0]), np.array([0.5, 4.0])
    y, dx = evaluate_block(b, x=x, u={"u": u})
    A, B, C, D = (np.array(MIMO[k]) for k in "ABCD")
    np.testing.assert_allclose(y["y"], C @ x + D @ u, rtol=1e-14)
    np.testing.assert_allclose(dx, A @ x + B @ u, rtol=1e-14)


def test_lti_derivative_outputs_are_exact_time_derivatives():
    sys3 = control.tf([1.0], [1.0, 2.0, 3.0, 4.0])  # relative degree 3: dy, ddy read no input
    b = LTI(sys3, n_derivatives=2)
    ss = control.ss(sys3)
    A, B, C = ss.A, ss.B.ravel(), ss.C
    x, u = np.array([0.1, -0.4, 0.7]), 2.0
    y, _ = evaluate_block(b, x=x, u={"u": u})
    xdot = A @ x + B * u
    np.testing.assert_allclose(float(y["dy"]), (C @ xdot).item(), rtol=1e-13)
    np.testing.assert_allclose(float(y["ddy"]), (C @ A @ xdot).item(), rtol=1e-13)
    assert b.output_ports["dy"].reads == () and b.output_ports["ddy"].reads == ()
    # Relative degree 1: dy reads u directly (C B != 0) and ddy is not available.
    assert LTI(control.tf([1.0], [1.0, 2.0]), n_derivatives=1).output_ports["dy"].reads == ("u",)
    with pytest.raises(bs.DiagramError, match="relative degree"):
        LTI(control.tf([1.0], [1.0, 2.0]), n_derivatives=2)


def test_lti_with_feedthrough_refuses_derivative_outputs():
    # y = C x + D u has dy = C x' + D u'; without u' the derivative output would be wrong.
    with pytest.raises(bs.DiagramError, match="strictly proper"):
        LTI(control.tf([2.0, 1.0], [1.0, 3.0]), n_derivatives=1)


def test_lti_rejects_malformed_systems():
    # (a discrete system, dt > 0, is a discrete block: tests/hybrid)
    with pytest.raises(bs.DiagramError, match="num and den"):
        LTI(num=[1.0])
    with pytest.raises(bs.DiagramError, match="expected"):
        LTI("not a system")


def test_mux_and_demux():
    y = out(Mux([1, 3, 2]), u={"u1": 1.0, "u2": [2.0, 3.0, 4.0], "u3": [5.0, 6.0]})["y"]
    np.testing.assert_array_equal(y, [1, 2, 3, 4, 5, 6])
    parts = out(Demux([2, 1, 3]), u={"u": np.arange(6.0)})
    assert parts["y1"].shape == (2,) and parts["y2"].shape == () and parts["y3"].shape == (3,)
    np.testing.assert_array_equal(parts["y1"], [0, 1])
    assert float(parts["y2"]) == 2.0
    np.testing.assert_array_equal(parts["y3"], [3, 4, 5])
    with pytest.raises(bs.DiagramError, match="positive"):
        Mux([2, 0])


def test_function_block():
    f, kw = LIBRARY["Function"]
    y, dx = evaluate_block(f(), x=[np.pi / 2, 0.25], u={"u": 0.5})
    np.testing.assert_allclose(y["y"], [1.5, 0.25])
    np.testing.assert_allclose(dx, [0.25, -9.81 + 0.5])
    nf = LIBRARY["Function-no-feedthrough"][0]()
    assert nf.output_ports["y"].reads == ()
    assert nf.compilable is False


def test_expression_values():
    e = Expression(["u[0]*v", "asinh(b*u[1]) - v", "sign(u[0])"], inputs={"u": 2, "v": 1},
                   params={"b": 1.5})
    y = out(e, t=2.0, u={"u": [-2.0, 0.4], "v": 3.0})["y"]
    np.testing.assert_allclose(y, [-6.0, np.arcsinh(0.6) - 3.0, -1.0], rtol=1e-15)
    d = Expression("0.02*sin(w*t) + 0.04*cos(0.02*t)", params={"w": 0.04})
    t = 7.0
    assert float(out(d, t=t)["y"]) == pytest.approx(0.02 * np.sin(0.04 * t) + 0.04 * np.cos(0.14))
    assert d.output_ports["y"].reads == ()  # a function of t alone reads no input
    cond = Expression("1 if u > 0 else -2", inputs={"u": 1})
    assert float(out(cond, u={"u": 0.3})["y"]) == 1.0
    assert float(out(cond, u={"u": -0.3})["y"]) == -2.0


@pytest.mark.parametrize("text, what", [
    ("__import__('os')", "calling"),
    ("u.real", "attribute"),
    ("eval('1')", "calling"),
    ("[x for x in u]", "ListComp"),
    ("lambda: 1", "Lambda"),
    ("'abc'", "literal"),
    ("q + 1", "unknown name 'q'"),
    ("sin(", "does not parse"),
])
def test_expression_refuses_anything_outside_the_whitelist(text, what):
    with pytest.raises(ExpressionError, match=what):
        Expression(text, inputs={"u": 1})
    assert issubclass(ExpressionError, bs.DiagramError)
