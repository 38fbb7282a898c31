"""linearize() against python-control's own interconnections; find_operating_point()."""

from __future__ import annotations

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.library import LTI, Expression, Integrator, Step, Sum

G1 = control.tf([1.0], [1.0, 1.0])
G2 = control.tf([2.0, 1.0], [1.0, 3.0, 2.5])
PLANT = control.tf([1.0], [1.0, 0.6, 2.0])
CTRL = control.tf([3.0, 2.0], [1.0, 4.0])  # proper, with direct feedthrough (D = 3)


def sorted_poles(sys) -> np.ndarray:
    p = np.asarray(control.poles(sys) if hasattr(control, "poles") else sys.poles())
    return p[np.lexsort((p.imag, p.real))]


def assert_same_poles(a, b, tol=1e-7):
    pa, pb = sorted_poles(a), sorted_poles(b)
    assert pa.shape == pb.shape, (pa, pb)
    np.testing.assert_allclose(pa, pb, rtol=0, atol=tol)


def series_diagram() -> bs.Diagram:
    d = bs.Diagram("series")
    d.add("g1", LTI(G1))
    d.add("g2", LTI(G2))
    d.connect("g1.y -> g2.u")
    d.expose_input("u", "g1.u")
    return d


def feedback_diagram(closed: bool = False) -> bs.Diagram:
    """``r -> (+) -> ctrl -> plant -> y`` with unity negative feedback.

    ``closed=True`` replaces the exposed reference by a Step block: no external inputs at all.
    """
    d = bs.Diagram("loop")
    d.add("e", Sum("+-"))
    d.add("ctrl", LTI(CTRL))
    d.add("plant", LTI(PLANT))
    d.connect("e.y -> ctrl.u")
    d.connect("ctrl.y -> plant.u")
    d.connect("plant.y -> e.u2")
    if closed:
        d.add("r", Step(t_step=1.0))
        d.connect("r.y -> e.u1")
    else:
        d.expose_input("r", "e.u1")
    return d


def test_linearize_series_matches_control_series():
    lin = bs.linearize(series_diagram(), inputs=["u"], outputs=["g2.y"])
    ref = control.series(G1, G2)
    assert_same_poles(lin, ref)
    assert control.dcgain(lin) == pytest.approx(control.dcgain(ref), rel=1e-8)
    # Same frequency response, not only the same poles and DC gain.
    w = np.array([0.1, 1.0, 10.0])
    np.testing.assert_allclose(lin(1j * w).ravel(), ref(1j * w).ravel(), rtol=1e-7)


def test_linearize_feedback_matches_control_feedback():
    lin = bs.linearize(feedback_diagram(), inputs=["r"], outputs=["plant.y"])
    ref = control.feedback(control.series(CTRL, PLANT), 1)
    assert_same_poles(lin, ref)
    assert control.dcgain(lin) == pytest.approx(control.dcgain(ref), rel=1e-8)


def test_linearize_names_states_inputs_outputs():
    lin = bs.linearize(feedback_diagram(), inputs=["r"], outputs=["plant.y", "ctrl.y"])
    assert lin.input_labels == ["r"]
    # python-control refuses '.' in input/output names: the separator is written '_' there.
    assert lin.output_labels == ["plant_y", "ctrl_y"]
    assert lin.state_labels == ["ctrl.x[0]", "plant.x[0]", "plant.x[1]"]


def test_linearize_closed_diagram_at_an_input_port():
    # No external inputs: python-control's own linearize has nothing to differentiate by;
    # here the input is an additive perturbation at the plant input port.
    d = feedback_diagram(closed=True)
    assert d.exposed_inputs == {}
    lin = bs.linearize(d, inputs=["plant.u"], outputs=["plant.y"])
    # Disturbance at the plant input to plant output: PLANT / (1 + PLANT * CTRL).
    ref = control.feedback(PLANT, CTRL)
    assert_same_poles(lin, ref)
    assert control.dcgain(lin) == pytest.approx(control.dcgain(ref), rel=1e-8)
    assert lin.input_labels == ["plant_u"]
    # Closed-loop poles are the same whichever loop point is used.
    assert_same_poles(lin, control.feedback(control.series(CTRL, PLANT), 1))


def test_linearize_input_port_element_selection_and_bad_names():
    d = bs.Diagram("mimo")
    d.add("g", LTI(A=[[-1.0, 0.0], [0.0, -2.0]], B=np.eye(2), C=np.eye(2)))
    d.add("src", Step(t_step=1.0, final=[0.0, 0.0]))
    d.connect("src.y -> g.u")
    lin = bs.linearize(d, inputs=["g.u[1]"], outputs=["g.y[1]"])
    assert lin.input_labels == ["g_u[1]"]
    assert lin.output_labels == ["g_y[1]"]
    assert control.dcgain(lin) == pytest.approx(0.5, rel=1e-8)
    with pytest.raises(bs.DiagramError, match=r"unknown input 'gg.u'.*'g.u'"):
        bs.linearize(d, inputs=["gg.u"], outputs=["g.y"])
    with pytest.raises(bs.DiagramError, match="no input port 'uu'"):
        bs.linearize(d, inputs=["g.uu"], outputs=["g.y"])


def test_linearize_refuses_names_that_coincide_for_python_control():
    from blocksim.library import Function

    d = bs.Diagram("clash")
    d.add("a", Function(lambda t, x, u, p: x, outputs={"b_y": ()}, n_states=1,
                        deriv=lambda t, x, u, p: -x, x0=[1.0]))
    d.add("a_b", Integrator())
    d.connect("a.b_y -> a_b.u")
    with pytest.raises(bs.DiagramError, match=r"'a_b_y'.*rename"):
        bs.linearize(d, outputs=["a.b_y", "a_b.y"])


# -- a nonlinear pendulum: trim and linearise --------------------------------------------------
G_L = 9.81  # g / l [1/s^2]
DAMP = 0.3


def pendulum() -> bs.Diagram:
    """``th' = w``, ``w' = -g/l sin(th) - c w + tau`` with the torque ``tau`` an exposed input."""
    d = bs.Diagram("pendulum")
    d.add("th", Integrator(x0=0.4))
    d.add("w", Integrator(x0=0.1))
    d.add("acc", Expression("-gl*sin(th) - c*w + tau", inputs={"th": 1, "w": 1, "tau": 1},
                            params={"gl": G_L, "c": DAMP}))
    d.connect("w.y -> th.u")
    d.connect("th.y -> acc.th")
    d.connect("w.y -> acc.w")
    d.connect("acc.y -> w.u")
    d.expose_input("tau", "acc.tau")
    return d


def test_operating_point_with_fixed_input_finds_the_equilibrium():
    tau = 0.5 * G_L  # sin(th) = 1/2
    op = bs.find_operating_point(pendulum(), inputs=["tau"], u0=[tau], fixed_inputs=[0])
    assert op.success
    np.testing.assert_allclose(op.x, [np.pi / 6, 0.0], atol=1e-10)
    assert op.u[0] == tau
    assert op.residual < 1e-10
    assert op.state_names == ["th.x[0]", "w.x[0]"]


def test_operating_point_with_fixed_state_finds_the_input():
    op = bs.find_operating_point(pendulum(), x0={"th": [np.pi / 4], "w": [0.0]},
                                 inputs=["tau"], u0=[0.0], fixed_states=["th"])
    assert op.success
    assert op.x[0] == np.pi / 4  # held
    np.testing.assert_allclose(op.u, [G_L * np.sin(np.pi / 4)], rtol=1e-10)
    assert abs(op.x[1]) < 1e-10


def test_operating_point_with_output_target():
    # Ask for the angle through an output constraint instead of fixing the state.
    op = bs.find_operating_point(pendulum(), inputs=["tau"], u0=[1.0], outputs=["th.y"],
                                 y0=[0.3])
    assert op.success
    np.testing.assert_allclose(op.x, [0.3, 0.0], atol=1e-10)
    np.testing.assert_allclose(op.u, [G_L * np.sin(0.3)], rtol=1e-9)
    np.testing.assert_allclose(op.y, [0.3], atol=1e-12)


def test_linearize_pendulum_at_its_operating_point():
    d = pendulum()
    op = bs.find_operating_point(d, inputs=["tau"], u0=[0.5 * G_L], fixed_inputs=[0])
    lin = bs.linearize(d, op.x, inputs=["tau"], outputs=["th.y"], input_values={"tau": op.u[0]})
    A_ref = np.array([[0.0, 1.0], [-G_L * np.cos(np.pi / 6), -DAMP]])
    np.testing.assert_allclose(lin.A, A_ref, atol=1e-7)
    np.testing.assert_allclose(lin.B, [[0.0], [1.0]], atol=1e-8)
    np.testing.assert_allclose(lin.C, [[1.0, 0.0]], atol=1e-8)


def test_trim_rejects_bad_requests():
    with pytest.raises(bs.DiagramError, match="unknown state 'phi'"):
        bs.find_operating_point(pendulum(), fixed_states=["phi"])
    with pytest.raises(bs.DiagramError, match="u0 has 2 elements"):
        bs.find_operating_point(pendulum(), inputs=["tau"], u0=[1.0, 2.0])
