"""A non-finite value stops the run, names the block and the time, and keeps the partial result."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import blocksim as bs
from blocksim.library import Expression, Function, Gain, Integrator


def log_diagram() -> bs.Diagram:
    """``x' = log(1 - t)``: the derivative is -inf at t = 1 and NaN after."""
    d = bs.Diagram("logrun")
    d.add("e", Expression("log(1 - t)"))
    d.add("i", Integrator())
    d.connect("e.y -> i.u")
    return d


def _nan_after_half(t, x, u, p):
    return [np.nan if t > 0.5 else 2.0 * u[0]]


def function_diagram(integrate: bool = True) -> bs.Diagram:
    """A Function block that returns NaN after t = 0.5, feeding an Integrator (or only a Gain)."""
    d = bs.Diagram("fnrun")
    d.add("src", Expression("1.0 + t"))
    d.add("bad", Function(_nan_after_half, inputs={"u": ()}, outputs={"y": ()}))
    d.connect("src.y -> bad.u")
    if integrate:
        d.add("i", Integrator())
        d.connect("bad.y -> i.u")
    else:
        d.add("g", Gain(3.0))
        d.connect("bad.y -> g.u")
    return d


def run_failing(diagram: bs.Diagram, **kw) -> bs.SimulationError:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's "invalid value in log"
        with pytest.raises(bs.SimulationError) as err:
            bs.simulate(diagram, 2.0, **kw)
    return err.value


def assert_partial_result_kept(err: bs.SimulationError, t_fail: float, tol: float) -> None:
    """The samples before the failure are all there, finite, and end within a log interval."""
    r = err.result
    assert isinstance(r, bs.SimulationResult)
    assert len(r.t) > 10
    assert r.t[0] == 0.0
    assert abs(err.time - t_fail) <= tol
    assert err.time - r.meta["log_dt"] - 1e-9 <= r.t[-1] <= err.time
    assert np.all(np.isfinite(r.Y)) and np.all(np.isfinite(r.X))
    assert r.meta["status"] == "failed" and "non-finite" in r.meta["error"]


# solver, settings, how close to t = 1 the failure is found, accuracy of the kept samples
# (Euler is first order: about dt/2 times the largest |x''| = 1/(1-t) = 10 on t < 0.9).
@pytest.mark.parametrize("solver, kw, tol, acc", [
    ("rk4", {"dt": 1e-3}, 2e-3, 1e-8),
    ("euler", {"dt": 1e-3}, 2e-3, 6e-3),
    ("RK45", {}, 1e-6, 1e-5),
    ("DOP853", {}, 1e-6, 1e-5),
    ("LSODA", {}, 1e-6, 1e-5),
])
def test_log_of_negative_stops_naming_block_and_time(solver, kw, tol, acc):
    err = run_failing(log_diagram(), solver=solver, **kw)
    assert err.block == "e" and err.port == "y"
    assert "block 'e'" in str(err) and "t = " in str(err)
    assert err.time == pytest.approx(1.0, abs=tol)
    assert_partial_result_kept(err, 1.0, tol)
    # The partial result is correct up to the failure: the integral of log(1 - t) on [0, t].
    r = err.result
    mask = r.t < 0.9
    exact = -(1 - r.t[mask]) * np.log(1 - r.t[mask]) - r.t[mask]
    np.testing.assert_allclose(r["i.y"][mask], exact, rtol=0, atol=acc)


# Fixed step: found at the end of the step that crosses 0.5. Adaptive: the solver's steps
# jump far past 0.5 on this smooth input, and the engine narrows the failing step down.
@pytest.mark.parametrize("solver, tol", [("rk4", 1e-3 + 1e-12), ("RK45", 1e-6), ("BDF", 1e-6)])
def test_function_returning_nan_stops_naming_block(solver, tol):
    err = run_failing(function_diagram(), solver=solver)
    assert err.block == "bad"
    assert "block 'bad'" in str(err)
    assert_partial_result_kept(err, 0.5, tol)
    np.testing.assert_allclose(err.result["bad.y"], 2.0 * (1.0 + err.result.t), rtol=1e-14)


@pytest.mark.parametrize("solver", ["rk4", "RK23"])
def test_nan_in_an_output_no_state_depends_on_also_stops(solver):
    # Nothing is integrated: the NaN can only be seen in the logged outputs.
    err = run_failing(function_diagram(integrate=False), solver=solver, log_dt=0.01)
    assert err.block == "bad" and err.port == "y"
    assert err.time == pytest.approx(0.51, abs=1e-9)  # the first logged sample after 0.5
    assert err.result.t[-1] == pytest.approx(0.5, abs=1e-9)
    assert np.all(np.isfinite(err.result["g.y"]))


def test_partial_result_can_be_saved(tmp_path):
    err = run_failing(log_diagram(), solver="rk4")
    path = err.result.save(tmp_path / "partial.npz")
    back = bs.SimulationResult.load(path)
    np.testing.assert_array_equal(back.t, err.result.t)
    np.testing.assert_array_equal(back["i.y"], err.result["i.y"])
    assert back.meta["status"] == "failed"


def sqrt_diagram() -> bs.Diagram:
    """``x' = sqrt(x - 0.5) - 10`` from x = 1: the state itself makes the square root NaN."""
    d = bs.Diagram("sqrtrun")
    d.add("x", Integrator(x0=1.0))
    d.add("f", Expression("sqrt(x - 0.5) - 10", inputs={"x": 1}))
    d.connect("x.y -> f.x")
    d.connect("f.y -> x.u")
    return d


@pytest.mark.parametrize("solver", ["rk4", "euler", "RK45", "BDF", "LSODA"])
def test_nan_caused_by_the_state_names_the_block_that_made_it(solver):
    # The NaN does not show at the last good state, only at the stage (or Newton iterate)
    # that went below 0.5; the engine diagnoses at that evaluation, not at the Integrator.
    err = run_failing(sqrt_diagram(), solver=solver)
    assert (err.block, err.port) == ("f", "y")
    # x reaches 0.5 at about t = 0.0525 (x' is close to -9.5 on the way).
    assert 0.05 < err.time < 0.054
    assert_partial_result_kept(err, err.time, 0.0)


@pytest.mark.parametrize("solver", ["RK45", "DOP853"])
def test_nan_met_only_by_an_overshooting_trial_step_does_not_stop_the_run(solver):
    # x' = -10 sqrt(x)^2 is -10 x for x >= 0 and NaN below. The exact solution never goes
    # negative, but at loose tolerances trial stages near the stability limit do; the engine
    # retries from the last accepted step with shorter steps instead of failing.
    d = bs.Diagram("overshoot")
    d.add("x", Integrator(x0=1.0))
    d.add("f", Expression("-10*sqrt(x)*sqrt(x)", inputs={"x": 1}))
    d.connect("x.y -> f.x")
    d.connect("f.y -> x.u")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = bs.simulate(d, 10.0, solver=solver, rtol=1e-3, atol=1e-3, log_dt=0.5)
    assert r.meta["status"] == "ok" and r.t[-1] == 10.0
    np.testing.assert_allclose(r["x.y"], np.exp(-10.0 * r.t), rtol=0, atol=1e-3)
