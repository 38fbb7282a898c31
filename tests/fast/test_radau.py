"""The compiled Radau loop is scipy's Radau: same steps, evaluations, Jacobians and numbers.

Each comparison runs scipy's solver (``integrate_adaptive``, as ``simulate`` runs it on the
compiled right-hand side) and the compiled loop on the same compiled plan. The loop does
scipy's arithmetic with the same BLAS products and the same LAPACK LU, so the numbers agree
bit for bit (compared with ``assert_array_equal``).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("numba")

import blocksim as bs  # noqa: E402
import blocksim.run.solvers as solvers  # noqa: E402
from bench.parts.stiff import vdp_diagram  # noqa: E402
from blocksim.analysis.jacobian import solver_jacobian  # noqa: E402
from blocksim.backends.numba import radau, radau_driver  # noqa: E402
from blocksim.backends.numba.plan import FastPlan  # noqa: E402
from blocksim.library import (  # noqa: E402
    LTI,
    Constant,
    Expression,
    Gain,
    Integrator,
    Step,
    Sum,
    UnitDelay,
)
from blocksim.model.block import Block  # noqa: E402
from blocksim.model.ports import Port  # noqa: E402
from blocksim.run.settings import RunSettings  # noqa: E402
from blocksim.run.solvers import Trajectory, integrate_adaptive  # noqa: E402


def counted_jacobians(monkeypatch) -> list[int]:
    """Count the calls of the diagram's Jacobian (both paths bind it through
    ``solvers.bound_jacobian``)."""
    calls = [0]
    saved = solvers.bound_jacobian

    def counted(jac, outputs, compiled):
        opts = saved(jac, outputs, compiled)
        fn = opts.get("jac")
        if fn is None:
            return opts

        def jac_counted(t, x):
            calls[0] += 1
            return fn(t, x)
        return {**opts, "jac": jac_counted}

    monkeypatch.setattr(solvers, "bound_jacobian", counted)
    return calls


def both(model: bs.CompiledModel, t_end: float, rtol: float, atol: float, log_dt: float,
         monkeypatch, max_step: float = math.inf, with_jac: bool = True
         ) -> tuple[Trajectory, Trajectory, int, int]:
    """(compiled loop, scipy's Radau, Jacobians of each) on the model's fast plan."""
    ctx = model.context()
    run = model.fast_plan().bind(ctx.P)
    x0 = np.array(ctx.x0)
    settings = RunSettings("Radau", 0.0, t_end, rtol=rtol, atol=atol, max_step=max_step,
                           log_dt=log_dt)
    times = settings.times(model.breakpoints(ctx.P), model.plan.rates)
    jac = solver_jacobian(model.plan, ctx.P, "Radau") if with_jac else {}
    assert run.plan.radau_applies(settings, jac)
    calls = counted_jacobians(monkeypatch)
    fast = run.integrate_radau(x0, times, settings, None, jac)
    n_fast = calls[0]
    ref = integrate_adaptive(run.rhs_checked, run.outputs, x0, times, settings, None,
                             rhs_checks_finite=True, hit=run.hit, jac=jac,
                             continuous=model.plan.layout.continuous_index)
    return fast, ref, n_fast, calls[0] - n_fast


def assert_same(fast: Trajectory, ref: Trajectory) -> None:
    assert (fast.n_steps, fast.n_rhs) == (ref.n_steps, ref.n_rhs)
    np.testing.assert_array_equal(fast.t, ref.t)
    np.testing.assert_array_equal(np.array(fast.X), np.array(ref.X))
    np.testing.assert_array_equal(np.array(fast.Y), np.array(ref.Y))


@pytest.fixture(scope="module")
def vdp():
    return vdp_diagram().build()


def test_the_constants_are_scipys():
    from scipy.integrate._ivp import radau as scipy_radau

    mod = radau.radau_module()
    for name in ("C", "E", "T", "TI", "P"):
        np.testing.assert_array_equal(getattr(mod, f"_{name}"), getattr(scipy_radau, name))
    np.testing.assert_array_equal(mod._TI_REAL, scipy_radau.TI_REAL)
    np.testing.assert_array_equal(mod._TI_COMPLEX, scipy_radau.TI_COMPLEX)
    assert mod.MU_REAL == scipy_radau.MU_REAL
    assert complex(mod.MU_COMPLEX_RE, mod.MU_COMPLEX_IM) == scipy_radau.MU_COMPLEX
    assert mod.NEWTON_MAXITER == scipy_radau.NEWTON_MAXITER
    assert (mod.MIN_FACTOR, mod.MAX_FACTOR) == (scipy_radau.MIN_FACTOR, scipy_radau.MAX_FACTOR)


def test_van_der_pol_mu_1000_step_for_step(vdp, monkeypatch):
    fast, ref, jf, jr = both(vdp, 900.0, 1e-9, 1e-9, 5.0, monkeypatch)  # past a jump
    assert fast.n_steps > 300 and jf > 20
    assert jf == jr
    assert_same(fast, ref)


def test_scipys_differences_when_no_jacobian_is_given(vdp, monkeypatch):
    fast, ref, _, _ = both(vdp, 900.0, 1e-8, 1e-8, 5.0, monkeypatch, with_jac=False)
    assert fast.n_steps > 200
    assert_same(fast, ref)


def stiff_linear() -> bs.Diagram:
    """x' = A x + B u, three states with eigenvalues from -1 to -1e4, a step input at 0.5."""
    A = np.array([[-1.0, 2.0, 0.0], [0.0, -100.0, 50.0], [1.0, 0.0, -1.0e4]])
    d = bs.Diagram("stiff_linear")
    d.add("u", Step(0.5, 0.0, 1.0))
    d.add("g", LTI(A=A, B=np.array([[1.0], [0.0], [1.0e4]]), C=np.eye(3), D=np.zeros((3, 1)),
                   x0=[1.0, -1.0, 0.5]))
    d.connect("u.y -> g.u")
    return d


def test_a_linear_stiff_system_across_a_breakpoint_and_with_max_step(monkeypatch):
    model = stiff_linear().build()
    fast, ref, jf, jr = both(model, 2.0, 1e-7, 1e-9, 0.01, monkeypatch, max_step=0.05)
    assert fast.n_steps > 40 and jf == jr
    assert_same(fast, ref)


def test_one_state(monkeypatch):
    d = bs.Diagram("decay")
    d.add("x", Integrator(x0=1.0))
    d.add("k", Gain(-1000.0))
    d.add("s", Sum("++"))
    d.add("c", Constant(2.0))
    d.connect_all(["x.y -> k.u", "k.y -> s.u1", "c.y -> s.u2", "s.y -> x.u"])
    fast, ref, jf, jr = both(d.build(), 1.0, 1e-8, 1e-10, 0.01, monkeypatch)
    assert jf == jr
    assert_same(fast, ref)


def sampled_loop() -> bs.Diagram:
    """A stiff plant under a sampled controller: sample hits between the pieces, held and
    discrete states beside the continuous ones (the solver sees the continuous ones)."""
    d = bs.Diagram("sampled")
    d.add("g", LTI(A=np.array([[0.0, 1.0], [-1.0e3, -1.0e2]]), B=np.array([[0.0], [1.0e3]]),
                   C=np.array([[1.0, 0.0]]), D=np.zeros((1, 1)), x0=[1.0, 0.0]))
    d.add("z", UnitDelay(0.05, x0=0.2))
    d.connect_all(["g.y -> z.u", "z.y -> g.u"])
    return d


def test_a_diagram_with_discrete_blocks(monkeypatch):
    model = sampled_loop().build()
    assert model.plan.layout.continuous_index is not None
    fast, ref, jf, jr = both(model, 1.0, 1e-8, 1e-10, 0.01, monkeypatch)
    assert jf == jr
    assert_same(fast, ref)


def vdp_expression() -> bs.Diagram:
    """Van der Pol with an Expression (no declared Jacobian: scipy's differences)."""
    d = bs.Diagram("vdp_expr")
    d.add("x1", Integrator(x0=2.0))
    d.add("x2", Integrator(x0=0.0))
    d.add("a", Expression("mu * (1 - p * p) * q - p", inputs={"p": 1, "q": 1},
                          params={"mu": 100.0}))
    d.connect_all(["x2.y -> x1.u", "x1.y -> a.p", "x2.y -> a.q", "a.y -> x2.u"])
    return d


def scipy_path(monkeypatch) -> None:
    """simulate(fast=True) with scipy's Radau on the compiled right-hand side."""
    monkeypatch.setattr(FastPlan, "radau_applies", lambda self, settings, jac: False)


def test_simulate_uses_it_and_equals_scipy_on_the_compiled_rhs(monkeypatch):
    model = vdp_expression().build()
    assert solver_jacobian(model.plan, model.context().P, "Radau") == {}
    kw = {"solver": "Radau", "rtol": 1e-8, "atol": 1e-8, "log_dt": 0.5, "fast": True}
    r = bs.simulate(model, 40.0, **kw)
    assert r.meta["fast_path"]["used"] and r.meta["fast_path"]["loop"] == "radau"
    # small chunks, progress after each: the same run
    monkeypatch.setattr(radau, "RADAU_CHUNK_STEPS", 3)
    clock = iter(range(0, 10**9)).__next__
    monkeypatch.setattr(radau_driver, "_time", SimpleNamespace(perf_counter=clock))
    seen: list[float] = []
    chunked = bs.simulate(model, 40.0, progress=seen.append, **kw)
    np.testing.assert_array_equal(chunked.X, r.X)
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] == 40.0
    scipy_path(monkeypatch)
    s = bs.simulate(model, 40.0, **kw)
    assert "loop" not in s.meta["fast_path"]
    assert (r.meta["n_rhs"], r.meta["n_steps"]) == (s.meta["n_rhs"], s.meta["n_steps"])
    np.testing.assert_array_equal(r.X, s.X)
    np.testing.assert_array_equal(r.Y, s.Y)


def failures(model: bs.CompiledModel, t_end: float, monkeypatch, **kw
             ) -> tuple[bs.SimulationError, bs.SimulationError]:
    """The error of a compiled-Radau run and of scipy's on the compiled right-hand side."""
    kw = {"solver": "Radau", "log_dt": t_end / 50, "fast": True, **kw}
    with pytest.raises(bs.SimulationError) as compiled:
        bs.simulate(model, t_end, **kw)
    assert compiled.value.result.meta["fast_path"]["loop"] == "radau"
    with monkeypatch.context() as mp:
        scipy_path(mp)
        with pytest.raises(bs.SimulationError) as plain:
            bs.simulate(model, t_end, **kw)
    return compiled.value, plain.value


def assert_same_failure(a: bs.SimulationError, b: bs.SimulationError) -> None:
    assert str(a) == str(b)
    ra, rb = a.result, b.result
    assert (ra.meta["n_rhs"], ra.meta["n_steps"]) == (rb.meta["n_rhs"], rb.meta["n_steps"])
    np.testing.assert_array_equal(ra.t, rb.t)
    np.testing.assert_array_equal(ra.X, rb.X)


def test_a_non_finite_derivative_fails_as_on_scipys_path(monkeypatch):
    # x' = -1 from 1, z' = sqrt(x): NaN once x < 0 (t > 1), found by narrowing restarts
    d = bs.Diagram("sqrt")
    d.add("c", Constant(-1.0))
    d.add("x", Integrator(x0=1.0))
    d.add("e", Expression("sqrt(u)", inputs={"u": 1}))
    d.add("z", Integrator(x0=0.0))
    d.connect_all(["c.y -> x.u", "x.y -> e.u", "e.y -> z.u"])
    a, b = failures(d.build(), 2.0, monkeypatch, rtol=1e-6, atol=1e-9)
    assert 1.0 <= a.time < 1.01
    assert_same_failure(a, b)


class Boom(Block):
    """``y = u``, raising once ``u`` passes 0.5."""

    scalar_kernel = True

    def __init__(self):
        super().__init__(inputs={"u": Port(())}, outputs={"y": Port(())})

    @staticmethod
    def outputs(t, x, u, p):
        if u[0] > 0.5:
            raise ValueError("boom")
        return (u[0],)


@pytest.mark.parametrize("in_rhs", [True, False])
def test_a_raising_block_fails_as_on_scipys_path(monkeypatch, in_rhs):
    # in the right-hand side, or only in the logged outputs
    d = bs.Diagram("boom")
    d.add("c", Constant(1.0))
    d.add("x", Integrator(x0=0.0))
    d.add("b", Boom())
    d.add("z", Integrator(x0=0.0))
    d.connect_all(["c.y -> x.u", "x.y -> b.u", "b.y -> z.u" if in_rhs else "c.y -> z.u"])
    a, b = failures(d.build(), 1.0, monkeypatch, rtol=1e-6, atol=1e-9)
    assert "boom" in str(a)
    assert_same_failure(a, b)


def test_the_evaluation_budget_stops_both_paths_alike(vdp, monkeypatch):
    a, b = failures(vdp, 900.0, monkeypatch, rtol=1e-9, atol=1e-9, max_rhs=1000)
    assert "max_rhs = 1000" in str(a)
    assert_same_failure(a, b)


def test_settings_and_jacobians_scipy_treats_otherwise_keep_scipy(vdp):
    plan = vdp.fast_plan()
    ok = RunSettings("Radau", 0.0, 1.0, rtol=1e-6, atol=1e-8)
    jac = solver_jacobian(vdp.plan, vdp.context().P, "Radau")
    assert plan.radau_applies(ok, jac) and plan.radau_applies(ok, {})
    assert not plan.radau_applies(ok.replace(rtol=1e-16), jac)  # scipy warns, raises rtol
    assert not plan.radau_applies(ok.replace(max_step=0.0), jac)  # scipy rejects it
    assert not plan.radau_applies(ok, {"jac_sparsity": np.eye(2)})  # grouped differences
    sparse = SimpleNamespace(sparse=True, __call__=None)
    assert not plan.radau_applies(ok, {"jac": lambda t, x, _s=sparse: _s})  # not ours: scipy
    jac["jac"].sparse = True  # CSC matrices: SuperLU
    try:
        assert not plan.radau_applies(ok, jac)
    finally:
        jac["jac"].sparse = False
