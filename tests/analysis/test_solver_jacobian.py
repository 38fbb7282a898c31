"""The implicit solvers' Jacobian bound to a run (signals from its outputs, compiled
elimination) and the compiled right-hand side called directly: the same numbers as before,
the same failures, and as many evaluations as scipy with the analytic Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from bench.parts.stiff import vdp_diagram
from blocksim.analysis.jacobian import DiagramJacobian, state_jacobian
from blocksim.backends.numba.jacobian import eliminate, eliminate_py
from blocksim.library import Expression, Integrator
from blocksim.run.direct import compiled_rhs
from blocksim.run.solvers import KernelFault, NonFinite, checked_rhs
from tests.analysis.cases import pvtol_nested, ring

numba = pytest.importorskip("numba")


@pytest.mark.parametrize("build", [lambda: vdp_diagram(7.0), pvtol_nested, lambda: ring(4)])
def test_bound_jacobian_equals_the_diagram_jacobian(build):
    model = build().build()
    run = model.bind(model.P)
    jac = state_jacobian(model.plan, model.P)
    dj = DiagramJacobian(model.plan)
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=model.n_states)
    jac(0.3, x0)  # the checked first call
    forms = {"kernels": jac, "outputs, numpy": jac.with_outputs(run.outputs, False),
             "outputs, compiled": jac.with_outputs(run.outputs, True)}
    assert forms["outputs, compiled"].compiled is not None
    for _ in range(3):
        x = rng.normal(size=model.n_states) * 3.0
        ref = dj(0.3, x, model.P)[1]
        for name, f in forms.items():
            got = f(0.3, x)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12, err_msg=name)


def test_compiled_elimination_is_the_numpy_one_on_a_random_coupling():
    rng = np.random.default_rng(5)
    n, ny = 6, 9
    parts = []
    for shape, lower in (((ny, ny), True), ((ny, n), False), ((n, ny), False), ((n, n), False)):
        M = rng.normal(size=shape) * (rng.random(shape) < 0.4)
        if lower:
            M = np.tril(M, -1)  # signals in schedule order
        r, c = np.nonzero(M)
        parts.append((r, c, M[r, c], M))
    R = np.concatenate([p[0] for p in parts]).astype(np.int64)
    C = np.concatenate([p[1] for p in parts]).astype(np.int64)
    V = np.concatenate([p[2] for p in parts])
    B = np.concatenate([[0], np.cumsum([p[0].size for p in parts])]).astype(np.int64)
    Gyy, Gyx, Gxy, Gxx = (p[3] for p in parts)
    ref = Gxx + Gxy @ np.linalg.solve(np.eye(ny) - Gyy, Gyx)
    Z = np.zeros((ny, n))
    np.testing.assert_allclose(eliminate()(V, R, C, B, n, ny, Z), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(eliminate_py(V, R, C, B, n, ny, Z), ref, rtol=1e-12, atol=1e-12)


def test_vdp_bound_jacobian_is_the_analytic_one_bit_for_bit():
    mu = 1000.0
    model = vdp_diagram(mu).build()
    fast = model.fast_plan().bind(model.P)
    jac = state_jacobian(model.plan, model.P).with_outputs(fast.outputs, True)
    for x in ([2.0, 0.0], [2.0, 0.0], [-0.3, 1.7], [1.9, -0.6]):
        x = np.array(x)
        ref = np.array([[0.0, 1.0], [-2.0 * mu * x[0] * x[1] - 1.0, mu * (1.0 - x[0] * x[0])]])
        assert np.array_equal(jac(0.0, x), ref)


def test_direct_rhs_gives_rhs_checked_numbers_and_its_failures():
    model = vdp_diagram(3.0).build()
    run = model.fast_plan().bind(model.P)
    assert compiled_rhs(run.rhs_checked) is not None
    assert compiled_rhs(run.rhs) is None and compiled_rhs(lambda t, x: x) is None
    last = [0.0, np.zeros(2)]
    fun = checked_rhs(run.rhs_checked, 2.0, last, rhs_checks_finite=True)
    slow = checked_rhs(run.rhs_checked, 2.0, last, rhs_checks_finite=True, direct=False)
    assert fun.__code__ is not slow.__code__
    for t, x in ((0.5, [2.0, 0.1]), (2.0, [1.0, -3.0]), (7.0, [0.3, 0.2])):
        x = np.array(x)
        a, b = fun(t, x), slow(t, x)
        assert np.array_equal(a, b) and a is not fun(t, x)  # a new array per call
    strided = np.array([2.0, 9.0, 0.1, 9.0])[::2]  # a column of num_jac's: copied
    assert np.array_equal(fun(0.5, strided), slow(0.5, strided))
    with pytest.raises(NonFinite) as e:
        fun(1.0, np.array([np.nan, 0.0]))
    assert e.value.t == 1.0 and np.isnan(e.value.x_bad[0])



def test_a_strided_state_takes_the_compiled_kernel_not_the_general_path():
    # scipy's num_jac (BDF, Radau without a Jacobian) passes strided columns: each failed
    # the kernel's signature first (a millisecond of numba's dispatch) and went the general
    # way, so a compiled BDF run was slower than the plain one
    from blocksim.run.direct import direct_rhs

    model = vdp_diagram(3.0).build()
    run = model.fast_plan().bind(model.P)
    general_calls = []

    def general(t, x):
        general_calls.append(t)
        return run.rhs(t, np.ascontiguousarray(x))

    def fault(t, x, exc):
        raise AssertionError("no fault expected")

    fun = direct_rhs(compiled_rhs(run.rhs_checked), 5.0, fault, general)
    y = np.array([1.5, -0.4])
    h_vecs = np.diag([1e-7, 1e-7])
    for col in (y[:, None] + h_vecs).T:  # what scipy's fun_vectorized hands over
        assert not col.flags.c_contiguous
        assert np.array_equal(fun(0.5, col), run.rhs(0.5, np.ascontiguousarray(col)))
    assert general_calls == []
    assert np.array_equal(fun(0.5, np.array([1, 2], dtype=np.int64) * 1.0), run.rhs(
        0.5, np.array([1.0, 2.0])))


def test_direct_rhs_names_a_raising_kernel():
    class Boom(Exception):
        pass

    def kernel(t, x, dx, P, W):
        raise Boom("kernel")

    from blocksim.run.direct import direct_rhs

    seen = []

    def fault(t, x, exc):
        seen.append((t, exc))
        raise KernelFault(t, x.copy(), exc)

    fun = direct_rhs((kernel, np.zeros(0), np.zeros(0), 1), 1.0, fault, lambda t, x: x)
    with pytest.raises(KernelFault):
        fun(3.0, np.ones(1))
    assert seen[0][0] == 3.0 and isinstance(seen[0][1], Boom)


def test_radau_makes_the_evaluations_of_solve_ivp_with_the_analytic_jacobian():
    from scipy.integrate import solve_ivp

    mu, t_end = 100.0, 30.0
    model = vdp_diagram(mu).build()
    r = bs.simulate(model, t_end, solver="Radau", rtol=1e-8, atol=1e-8, fast=True,
                    log_dt=t_end / 10)

    def f(t, x):
        return np.array([x[1], mu * (1.0 - x[0] * x[0]) * x[1] - x[0]])

    def jac(t, x):
        return np.array([[0.0, 1.0], [-2.0 * mu * x[0] * x[1] - 1.0, mu * (1.0 - x[0] * x[0])]])

    ref = solve_ivp(f, (0.0, t_end), [2.0, 0.0], method="Radau", rtol=1e-8, atol=1e-8, jac=jac)
    assert r.meta["n_rhs"] == ref.nfev
    assert r.meta["n_steps"] == ref.t.size - 1
    np.testing.assert_array_equal(r.X[-1], ref.y[:, -1])


def test_a_constant_jacobian_is_taken_once_and_only_where_declared(monkeypatch):
    from blocksim.analysis.coupling import constant_jacobian

    assert constant_jacobian(Integrator())
    assert not constant_jacobian(Integrator(lower=0.0))  # redefines jacobian(), no declaration

    class Own(Integrator):
        def jacobian(self, t, x, u, p):
            return super().jacobian(t, x, u, p)

    assert not constant_jacobian(Own()) and not constant_jacobian(Expression("x", inputs={"x": 1}))
    calls = []
    original = Integrator.jacobian

    def counted(self, t, x, u, p):
        calls.append(t)
        return original(self, t, x, u, p)

    monkeypatch.setattr(Integrator, "jacobian", counted)
    monkeypatch.setattr(Integrator, "constant_jacobian", True, raising=False)
    model = vdp_diagram(5.0).build()
    jac = state_jacobian(model.plan, model.P)
    x = np.array([0.4, -1.2])
    first = jac(0.0, x)
    n_first = len(calls)
    assert n_first >= 2
    for k in range(3):
        np.testing.assert_allclose(jac(0.1 * k, x), first, rtol=0, atol=0)
    assert len(calls) == n_first
