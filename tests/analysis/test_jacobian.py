"""The diagram's Jacobian by the chain rule over the plan, and what the implicit solvers get."""

from __future__ import annotations

import control
import numpy as np
import pytest

import blocksim as bs
from bench.parts.stiff import VdpAccel, vdp_diagram
from blocksim.analysis.jacobian import (
    DiagramJacobian,
    jacobian_pattern,
    solver_jacobian,
    state_jacobian,
)
from blocksim.library import Expression, Integrator
from tests.analysis.cases import G, M, pvtol_nested
from tests.analysis.cases import ring as cases_ring


def block_ss(model: bs.CompiledModel, name: str, inputs: str, outputs: str) -> control.StateSpace:
    """An LTI leaf's own realisation, from its declared Jacobian."""
    li = model.leaf_index[name]
    b = model.blocks[li]
    x = np.zeros(b.n_states)
    J = b.jacobian(0.0, x, np.zeros(b.input_size()), model.P[model.leaf_p[li]])
    return control.ss(J["dx_dx"], J["dx_du"], J["dy_dx"], J["dy_du"], inputs=inputs,
                      outputs=outputs, name=name)


def test_pvtol_nested_at_t0_away_from_equilibrium_matches_the_interconnection():
    model = pvtol_nested().build()
    rng = np.random.default_rng(0)
    x = rng.uniform(-40.0, 40.0, model.n_states)
    _, dX = model.evaluate(0.0, x)
    assert np.max(np.abs(dX)) > 400.0  # far from an equilibrium
    lin = bs.linearize(model, x, inputs=["r.y"], outputs=["po.y"], t=0.0)
    parts = [block_ss(model, "co", "eo", "v1"), block_ss(model, "ci", "ei", "u1"),
             block_ss(model, "pi", "u1", "theta"), block_ss(model, "po", "F", "x"),
             control.summing_junction(["r", "-x"], "eo", name="sum_o"),
             control.summing_junction(["v1", "-theta"], "ei", name="sum_i"),
             control.ss([], [], [], [[1.0, -M * G]], inputs=["u1", "theta"], outputs="F",
                        name="force")]
    ref = control.interconnect(parts, inplist=["r"], outlist=["x"])
    assert list(model.state_slices) == ["co", "ci", "pi", "po"]  # the interconnection's order
    for mine, theirs in ((lin.A, ref.A), (lin.B, ref.B), (lin.C, ref.C), (lin.D, ref.D)):
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-10)
    assert lin.jacobian_sources == {"exact": ["eo", "co", "ei", "ci", "pi", "mg", "force",
                                              "po"], "finite_differences": ["r"]}


def test_blocks_without_a_jacobian_are_differentiated_alone():
    d = bs.Diagram("pendulum")
    d.add("th", Integrator(x0=0.4))
    d.add("w", Integrator(x0=0.1))
    d.add("acc", Expression("-gl*sin(th) - c*w", inputs={"th": 1, "w": 1},
                            params={"gl": 9.81, "c": 0.3}))
    d.connect("w.y -> th.u")
    d.connect("th.y -> acc.th")
    d.connect("w.y -> acc.w")
    d.connect("acc.y -> w.u")
    lin = bs.linearize(d, outputs=["acc.y"], inputs=["w.u"])
    ref = bs.linearize(d, outputs=["acc.y"], inputs=["w.u"], method="differences")
    np.testing.assert_allclose(lin.A, [[0.0, 1.0], [-9.81 * np.cos(0.4), -0.3]], atol=1e-8)
    np.testing.assert_allclose(lin.A, ref.A, atol=1e-8)
    np.testing.assert_allclose(lin.C, ref.C, atol=1e-8)
    assert lin.jacobian_sources["finite_differences"] == ["acc"]
    assert ref.jacobian_sources["exact"] == []


def test_openings_and_port_perturbations_in_the_chain_rule():
    model = pvtol_nested().build()
    x = np.linspace(-1.0, 1.0, model.n_states)
    for kw in ({"inputs": ["ci.u"], "outputs": ["pi.y"], "openings": ["co.y"]},
               {"inputs": ["force.y", "r.y"], "outputs": ["po.y", "ci.y"],
                "openings": ["ei.u2"]}):
        exact = bs.linearize(model, x, **kw)
        fd = bs.linearize(model, x, method="differences", **kw)
        for a, b in ((exact.A, fd.A), (exact.B, fd.B), (exact.C, fd.C), (exact.D, fd.D)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)


def test_state_jacobian_later_calls_repeat_the_checked_first_call():
    for model in (vdp_diagram().build(), pvtol_nested().build()):
        jac = state_jacobian(model.plan, model.P)
        dj = DiagramJacobian(model.plan)
        rng = np.random.default_rng(1)
        for _ in range(3):
            x = rng.normal(size=model.n_states)
            ref = dj(0.5, x, model.P)[1]
            np.testing.assert_allclose(jac(0.5, x), ref, rtol=1e-13, atol=1e-12)


def test_vdp_state_jacobian_is_the_analytic_one():
    model = vdp_diagram(mu=7.0).build()
    jac = state_jacobian(model.plan, model.P)
    for x in ([2.0, 0.0], [-0.3, 1.7]):
        jac(0.0, np.array(x))  # the checked call
        ref = [[0.0, 1.0], [-2.0 * 7.0 * x[0] * x[1] - 1.0, 7.0 * (1.0 - x[0] ** 2)]]
        np.testing.assert_allclose(jac(0.0, np.array(x)), ref, rtol=1e-14, atol=1e-14)


def test_pattern_and_what_the_solvers_get():
    ring = cases_ring(10).build()
    pat = jacobian_pattern(ring.plan)
    expect = np.eye(10, dtype=bool) | np.roll(np.eye(10, dtype=bool), 1, axis=1).T
    np.testing.assert_array_equal(pat, expect)
    assert set(solver_jacobian(ring.plan, ring.P, "Radau")) == {"jac_sparsity"}
    assert solver_jacobian(ring.plan, ring.P, "LSODA") == {}  # no pattern option there
    assert solver_jacobian(ring.plan, ring.P, "RK45") == {}
    vdp = vdp_diagram().build()
    assert set(solver_jacobian(vdp.plan, vdp.P, "BDF")) == {"jac"}


@pytest.mark.parametrize("method", ["Radau", "BDF", "LSODA"])
def test_implicit_solvers_with_the_diagram_jacobian(method):
    from scipy.integrate import solve_ivp

    mu = 50.0
    model = vdp_diagram(mu).build()
    r = bs.simulate(model, 20.0, solver=method, rtol=1e-8, atol=1e-10, log_dt=1.0)

    def f(t, x):
        return [x[1], mu * (1 - x[0] ** 2) * x[1] - x[0]]

    ref = solve_ivp(f, (0.0, 20.0), [2.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.X[-1], ref.y[:, -1], rtol=1e-5, atol=1e-6)


def test_declared_jacobian_of_the_wrong_shape_is_named():
    class Bad(VdpAccel):
        def jacobian(self, t, x, u, p):
            return {"dy_du": np.zeros((2, 2))}

    d = bs.Diagram("bad")
    d.add("x1", Integrator(x0=2.0))
    d.add("x2", Integrator(x0=0.0))
    d.add("acc", Bad(3.0))
    for w in ("x2.y -> x1.u", "x1.y -> acc.x1", "x2.y -> acc.x2", "acc.a -> x2.u"):
        d.connect(w)
    with pytest.raises(bs.DiagramError, match=r"block 'acc': jacobian\(\)\['dy_du'\] has shape"):
        bs.linearize(d, outputs=["acc.a"], inputs=["x1.u"])


def test_simulate_hands_radau_the_diagram_jacobian(monkeypatch):
    calls = []
    original = VdpAccel.jacobian

    def counted(self, t, x, u, p):
        calls.append(t)
        return original(self, t, x, u, p)

    monkeypatch.setattr(VdpAccel, "jacobian", counted)
    model = vdp_diagram(50.0).build()
    bs.simulate(model, 5.0, solver="Radau", rtol=1e-8, atol=1e-10, log_dt=1.0)
    assert len(calls) >= 2  # the checked first call and the fast ones after it
    calls.clear()
    bs.simulate(model, 5.0, solver="RK45", rtol=1e-8, atol=1e-10, log_dt=1.0)
    assert calls == []  # an explicit solver gets none
