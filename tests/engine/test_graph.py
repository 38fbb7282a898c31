"""Port-level loop analysis (no false loops) and hierarchical subsystems."""

from __future__ import annotations

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim import Block, Port
from blocksim.library import LTI, Expression, Gain, Integrator, Mux, Sum


class PlantWithOutputMap(Block):
    """``x' = u``; output ``x`` reads the state only, output ``z = x + u`` feeds ``u`` through."""

    def __init__(self, x0: float = 1.0):
        super().__init__(inputs={"u": Port()},
                         outputs={"x": Port(reads=()), "z": Port(reads=("u",))},
                         n_states=1, x0=[x0])

    @staticmethod
    def outputs(t, x, u, p):
        return x[0], x[0] + u[0]

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0],)


def integrator_subsystem() -> bs.Diagram:
    """``x' = u - 0.5 x``, ``y = x``: from outside, just a block with an input and an output."""
    sub = bs.Diagram("intsub")
    sub.add("sum", Sum("+-"))
    sub.add("int", Integrator(x0=1.0))
    sub.add("leak", Gain(0.5))
    sub.connect("sum.y -> int.u")
    sub.connect("int.y -> leak.u")
    sub.connect("leak.y -> sum.u2")
    sub.expose_input("u", "sum.u1")
    sub.expose_output("y", "int.y")
    return sub


def test_feedback_through_an_integrator_inside_a_subsystem_is_not_a_loop():
    # A block-level analysis would see 'sub' (input and output) in a cycle with 'k'.
    d = bs.Diagram("top")
    d.add("sub", integrator_subsystem())
    d.add("k", Gain(-2.0))
    d.connect("sub.y -> k.u")
    d.connect("k.y -> sub.u")
    r = bs.simulate(d, 3.0, solver="rk4", dt=1e-3)
    # x' = -2x - 0.5x: x = exp(-2.5 t)
    np.testing.assert_allclose(r["sub.int.y"], np.exp(-2.5 * r.t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(r["k.y"], -2.0 * r["sub.int.y"], rtol=1e-15)


def test_block_with_one_state_output_and_one_feedthrough_output():
    d = bs.Diagram("top")
    d.add("plant", PlantWithOutputMap(x0=1.0))
    d.add("k", Gain(-3.0))
    d.connect("plant.x -> k.u")  # loop closed through the state-only output: fine
    d.connect("k.y -> plant.u")
    m = d.build()
    # The plant is evaluated twice in the schedule: its state output before k, z after.
    plant_calls = [c.ports for c in m.calls if m.leaves[c.leaf] == "plant"]
    assert plant_calls == [("x",), ("z",)]
    r = bs.simulate(m, 2.0, solver="rk4", dt=1e-3)
    x = np.exp(-3.0 * r.t)
    np.testing.assert_allclose(r["plant.x"], x, rtol=0, atol=1e-11)
    np.testing.assert_allclose(r["plant.z"], x - 3.0 * x, rtol=0, atol=1e-11)


def test_same_block_closed_through_its_feedthrough_output_is_a_loop():
    d = bs.Diagram("top")
    d.add("plant", PlantWithOutputMap())
    d.add("k", Gain(-3.0))
    d.connect("plant.z -> k.u")
    d.connect("k.y -> plant.u")
    with pytest.raises(bs.AlgebraicLoopError) as err:
        d.build()
    assert err.value.cycle[0] in ("plant.z", "k.y")
    assert set(err.value.cycle) == {"plant.z", "k.u", "k.y", "plant.u"}


def test_strictly_proper_lti_in_a_loop_is_not_a_loop():
    d = bs.Diagram("top")
    d.add("e", Sum("+-"))
    d.add("g", LTI(control.tf([1.0], [1.0, 1.0]), n_derivatives=1))
    d.add("r", Expression("1.0"))
    d.connect("r.y -> e.u1")
    d.connect("e.y -> g.u")
    d.connect("g.y -> e.u2")
    r = bs.simulate(d, 4.0, solver="rk4", dt=1e-3)
    # y' = -y + (1 - y): y = (1 - exp(-2t)) / 2, and dy is its exact derivative.
    np.testing.assert_allclose(r["g.y"], 0.5 * (1 - np.exp(-2 * r.t)), atol=1e-11)
    np.testing.assert_allclose(r["g.dy"], np.exp(-2 * r.t), atol=1e-11)


# -- hierarchy --------------------------------------------------------------------------------
def inner() -> bs.Diagram:
    """Exposed input fanned out to two gains; outputs: their sum and element 1 of a Mux."""
    d = bs.Diagram("inner")
    d.add("g1", Gain(2.0))
    d.add("g2", Gain(-3.0))
    d.add("s", Sum("++"))
    d.add("m", Mux([1, 1]))
    d.expose_input("u", ["g1.u", "g2.u"])
    d.connect("g1.y -> s.u1")
    d.connect("g2.y -> s.u2")
    d.connect("g1.y -> m.u1")
    d.connect("g2.y -> m.u2")
    d.expose_output("y", "s.y")
    d.expose_output("b", "m.y[1]")
    return d


def middle() -> bs.Diagram:
    d = bs.Diagram("middle")
    d.add("inner", inner())
    d.add("integ", Integrator(x0=1.0))
    d.add("lti", LTI(control.tf([1.0], [1.0, 1.0])))
    d.expose_input("u", "inner.u")
    d.connect("inner.y -> integ.u")
    d.connect("inner.b -> lti.u")
    d.expose_output("x", "integ.y")
    d.expose_output("z", "lti.y")
    return d


def hierarchical() -> bs.Diagram:
    d = bs.Diagram("top")
    d.add("src", Expression("sin(t)"))
    d.add("fb", Gain(-0.5))
    d.add("add", Sum("++"))
    d.add("mid", middle())
    d.connect("src.y -> add.u1")
    d.connect("fb.y -> add.u2")
    d.connect("add.y -> mid.u")
    d.connect("mid.x -> fb.u")
    d.expose_output("x", "mid.x")
    d.expose_output("z", "mid.z")
    return d


def flat() -> bs.Diagram:
    d = bs.Diagram("flat")
    d.add("src", Expression("sin(t)"))
    d.add("fb", Gain(-0.5))
    d.add("add", Sum("++"))
    d.add("g1", Gain(2.0))
    d.add("g2", Gain(-3.0))
    d.add("s", Sum("++"))
    d.add("m", Mux([1, 1]))
    d.add("integ", Integrator(x0=1.0))
    d.add("lti", LTI(control.tf([1.0], [1.0, 1.0])))
    d.connect_all(["src.y -> add.u1", "fb.y -> add.u2", "add.y -> g1.u", "add.y -> g2.u",
                   "g1.y -> s.u1", "g2.y -> s.u2", "g1.y -> m.u1", "g2.y -> m.u2",
                   "s.y -> integ.u", "m.y[1] -> lti.u", "integ.y -> fb.u"])
    return d


@pytest.mark.parametrize("solver", ["rk4", "RK45"])
def test_nested_subsystems_equal_the_flat_diagram(solver):
    kw = {"dt": 1e-3} if solver == "rk4" else {"rtol": 1e-9, "atol": 1e-12}
    h = bs.simulate(hierarchical(), 5.0, solver=solver, log_dt=0.01, **kw)
    f = bs.simulate(flat(), 5.0, solver=solver, log_dt=0.01, **kw)
    np.testing.assert_array_equal(h.t, f.t)
    pairs = {"mid.integ.y": "integ.y", "mid.lti.y": "lti.y", "mid.inner.g2.y": "g2.y",
             "mid.inner.m.y": "m.y", "add.y": "add.y", "x": "integ.y", "z": "lti.y"}
    for hn, fn in pairs.items():
        np.testing.assert_allclose(h[hn], f[fn], rtol=1e-12, atol=1e-12, err_msg=hn)
    # The run is not trivial: the states move.
    assert np.ptp(f["integ.y"]) > 0.1 and np.ptp(f["lti.y"]) > 0.1


def test_hierarchical_names_and_sizes():
    m = hierarchical().build()
    assert "mid.inner.g1" in m.leaves and "mid.integ" in m.leaves
    assert m.state_names == ["mid.integ.x[0]", "mid.lti.x[0]"]
    assert m.n_states == 2
    # The exposed outputs of the top diagram are signals too.
    assert m.signal("x").index.tolist() == m.signal("mid.integ.y").index.tolist()


def test_top_level_exposed_input_takes_its_value_per_run():
    d = bs.Diagram("top")
    d.add("int", Integrator())
    d.expose_input("rate", "int.u")
    r1 = bs.simulate(d, 1.0, inputs={"rate": 2.0})
    r2 = bs.simulate(d, 1.0, inputs={"rate": -0.5})
    assert r1["int.y"][-1] == pytest.approx(2.0, abs=1e-12)
    assert r2["int.y"][-1] == pytest.approx(-0.5, abs=1e-12)
    r0 = bs.simulate(d, 1.0)  # the value is restored after each run: the default is zero
    assert r0["int.y"][-1] == 0.0


def test_exposed_input_fans_out_with_element_selection():
    d = bs.Diagram("sub")
    d.add("a", Gain(1.0))
    d.add("b", Gain(10.0, shape=2))
    d.expose_input("v", ["a.u", "b.u[1]"])
    d.add("c", Expression("0.0"))
    d.connect("c.y -> b.u[0]")
    top = bs.Diagram("top")
    top.add("src", Expression("1.0 + t"))
    top.add("sub", d)
    top.connect("src.y -> sub.v")
    r = bs.simulate(top, 1.0, dt=0.5, log_dt=0.5)
    np.testing.assert_allclose(r["sub.a.y"], 1.0 + r.t)
    np.testing.assert_allclose(r["sub.b.y"][:, 1], 10.0 * (1.0 + r.t))
    np.testing.assert_array_equal(r["sub.b.y"][:, 0], 0.0)


def test_diagram_containing_itself_is_refused():
    d = bs.Diagram("self")
    d.add("g", Gain(1.0))
    d.expose_input("u", "g.u")
    d.expose_output("y", "g.y")
    d.add("me", d)
    with pytest.raises(bs.DiagramError, match="contains itself"):
        d.build()
