"""The compiled RK45 loop is scipy's RK45: same steps, same evaluations, same numbers.

Each comparison runs scipy's solver (``integrate_adaptive``) and the compiled loop on the same
compiled right-hand side. The loop does scipy's arithmetic with the same BLAS products, so the
numbers agree bit for bit here; the tolerance is the suite's 1e-12 of each signal's scale.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("numba")

import blocksim as bs  # noqa: E402
from blocksim.backends.numba import rk45  # noqa: E402
from blocksim.files import DiagramFile  # noqa: E402
from blocksim.library import Expression, Integrator  # noqa: E402
from blocksim.run.settings import RunSettings  # noqa: E402
from blocksim.run.solvers import Trajectory, integrate_adaptive  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TDNDO = ROOT / "diagrams" / "bench" / "td_ndo_loop.toml"
FIG1 = ROOT / "diagrams" / "fig1_ahv_dsc_ndo.toml"
RTOL = 1e-12


def both(model: bs.CompiledModel, t_end: float, rtol: float, atol: float, log_dt: float,
         breakpoints: tuple[float, ...] = (), max_step: float = math.inf,
         params: dict | None = None) -> tuple[Trajectory, Trajectory]:
    """(compiled loop, scipy's RK45) from the model's initial state on its fast plan."""
    ctx = model.context(params)
    run = model.fast_plan().bind(ctx.P)
    x0 = np.array(ctx.x0)
    settings = RunSettings("RK45", 0.0, t_end, rtol=rtol, atol=atol, max_step=max_step,
                           log_dt=log_dt, breakpoints=breakpoints)
    times = settings.times(model.breakpoints(ctx.P))
    fast = run.integrate_rk45(x0, times, settings, None)
    ref = integrate_adaptive(run.rhs_checked, run.outputs, x0, times, settings, None,
                             rhs_checks_finite=True)
    return fast, ref


def assert_same(fast: Trajectory, ref: Trajectory) -> None:
    assert (fast.n_steps, fast.n_rhs) == (ref.n_steps, ref.n_rhs)
    np.testing.assert_array_equal(fast.t, ref.t)
    for a, b in ((np.array(fast.X), np.array(ref.X)), (np.array(fast.Y), np.array(ref.Y))):
        scale = np.maximum(np.max(np.abs(b), axis=0), 1e-300)
        np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=RTOL)


@pytest.fixture(scope="module")
def tdndo():
    return DiagramFile.read(TDNDO).build()


@pytest.fixture(scope="module")
def fig1():
    from ahv_blocks.registry import register

    register()
    return DiagramFile.read(FIG1)


def test_the_tableau_is_scipys(tdndo):
    from scipy.integrate import RK45

    from blocksim.backends.numba.loops import loops_module

    mod = loops_module()
    for name in "ACBEP":
        np.testing.assert_array_equal(getattr(mod, f"_RK45_{name}"), getattr(RK45, name))


def test_td_ndo_loop_step_for_step(tdndo):
    assert_same(*both(tdndo, 30.0, 1e-6, 1e-8, 0.01))


def test_breakpoints_max_step_and_a_coarse_tolerance(tdndo):
    # Pieces end at off-grid breakpoints (clipped last steps, clamped times), a max_step
    # caps the steps, and at rtol 1e-3 steps are rejected now and then.
    fast, ref = both(tdndo, 10.0, 1e-3, 1e-6, 0.05, breakpoints=(1.2345, 6.0), max_step=0.3)
    assert_same(fast, ref)
    fast, ref = both(tdndo, 10.0, 1e-3, 1e-6, 0.05)
    assert_same(fast, ref)


def test_ahv_loop_across_an_early_switch_on(fig1):
    model = fig1.build(overrides={"t_on": 2.0})
    fast, ref = both(model, 4.0, 1e-7, 1e-9, 0.01, params={"unc.Lambda": 15.0})
    assert fast.n_steps > 300
    assert_same(fast, ref)


def test_simulate_uses_it_and_reports_progress(tdndo, monkeypatch):
    # Small chunks: the loop returns to Python often; the result does not change.
    kw = {"solver": "RK45", "rtol": 1e-6, "atol": 1e-8, "log_dt": 0.1}
    whole = bs.simulate(tdndo, 20.0, fast=True, **kw)
    monkeypatch.setattr(rk45, "RK45_CHUNK_STEPS", 3)
    clock = iter(range(0, 10**9)).__next__  # a second per reading: progress after each chunk
    monkeypatch.setattr(rk45, "_time", SimpleNamespace(perf_counter=clock))
    seen: list[float] = []
    chunked = bs.simulate(tdndo, 20.0, fast=True, progress=seen.append, **kw)
    np.testing.assert_array_equal(chunked.X, whole.X)
    assert chunked.meta["n_steps"] == whole.meta["n_steps"]
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] == 20.0


def test_one_step_below_the_time_resolution_after_a_restart_is_no_collapse():
    # x' = -x(t - 1) from x = 1 (history 1) reaches x(1) = 0 to round-off, where the delay's
    # breakpoint restarts the solver: scipy's initial-step rule then takes ten ulps of t as
    # its first step and grows it tenfold a step. That one step must not stop the run (it
    # did, at rtol <= 1e-8); the method of steps gives x = t^2/2 - 2t + 3/2 on [1, 2].
    from blocksim.library import Gain, TransportDelay

    d = bs.Diagram("delayed_loop")
    d.add("x", Integrator(x0=1.0))
    d.add("lag", TransportDelay(1.0, Ts=0.01, initial=1.0))
    d.add("neg", Gain(-1.0))
    d.connect_all(["x.y -> lag.u", "lag.y -> neg.u", "neg.y -> x.u"])
    model = d.build()
    runs = [bs.simulate(model, 2.0, solver="RK45", rtol=1e-10, atol=1e-12, log_dt=0.05,
                        fast=fast) for fast in (True, False)]
    t = runs[0].t
    exact = np.where(t <= 1.0, 1.0 - t, t * t / 2 - 2 * t + 1.5)
    # 1e-15 but for the last steps, whose delayed times straddle the kink of x at t = 1 (the
    # cubic stencil is exact on either side, not across it)
    assert np.max(np.abs(runs[0]["x.y"] - exact)[:-1]) < 1e-13
    assert abs(runs[0]["x.y"][-1] - exact[-1]) < 1e-7
    np.testing.assert_allclose(runs[0].X, runs[1].X, rtol=0, atol=1e-12)
    assert runs[0].meta["n_steps"] == runs[1].meta["n_steps"]


def test_a_step_below_the_time_resolution_stops_both_paths_alike():
    # x' = x^2, x(0) = 1 blows up at t = 1: the steps shrink to nothing. Both paths stop at
    # the first step inside the horizon below the run's time resolution (long before
    # scipy's own limit of 10 ulp), with the same message, counts and states.
    d = bs.Diagram("blowup")
    d.add("i", Integrator(x0=1.0))
    d.add("e", Expression("u * u", inputs={"u": 1}))
    d.connect_all(["i.y -> e.u", "e.y -> i.u"])
    model = d.build()
    errs = []
    for fast in (True, False):
        with pytest.raises(bs.SimulationError) as info:
            bs.simulate(model, 2.0, solver="RK45", log_dt=0.01, fast=fast)
        errs.append(info.value)
    assert "below the time resolution of the run" in str(errs[0])
    assert str(errs[0]) == str(errs[1])
    a, b = errs[0].result, errs[1].result
    assert (a.meta["n_rhs"], a.meta["n_steps"]) == (b.meta["n_rhs"], b.meta["n_steps"])
    np.testing.assert_array_equal(a.X, b.X)


def test_settings_scipy_treats_specially_keep_scipy(tdndo):
    plan = tdndo.fast_plan()
    ok = RunSettings("RK45", 0.0, 1.0, rtol=1e-6, atol=1e-8)
    assert plan.rk45_applies(ok)
    assert not plan.rk45_applies(ok.replace(rtol=1e-16))  # scipy warns and raises rtol
    assert not plan.rk45_applies(ok.replace(max_step=0.0))  # scipy rejects it
