"""The adaptive solvers measure their error over the continuous states only: discrete states
and held outputs (zero derivative between hits) must not dilute the RMS norm. A continuous
plant gives the same steps with and without an unconnected discrete block of many states
(the pieces made equal by giving the plain plant the discrete block's hits as breakpoints),
on scipy's solvers (plain and compiled right-hand side), the compiled RK45, the batched
path and the event loop."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.library import LTI, Constant, DiscreteStateSpace, Relay, Sine
from blocksim.run.batch import simulate_batch
from blocksim.run.partial import WHOLE, continuous_part

TS, T_END, N_TAPS = 0.5, 4.9, 100
HITS = tuple(TS * k for k in range(1, 100) if TS * k < T_END)


def plant(with_taps: bool, relay: bool = False) -> bs.Diagram:
    """A lightly damped second-order plant driven by a sine; with ``with_taps`` a 100-state
    discrete filter beside it (fed by a constant, so its states grow to about 10)."""
    d = bs.Diagram("norm")
    d.add("src", Sine(amplitude=1.0, omega=3.0))
    d.add("p", LTI(num=[4.0], den=[1.0, 0.4, 4.0]))
    d.connect("src.y", "p.u")
    if relay:  # a zero-crossing guard: the event loop
        d.add("r", Relay(on_point=0.1, off_point=-0.1))
        d.connect("p.y", "r.u")
    if with_taps:
        d.add("c", Constant(1.0))
        d.add("taps", DiscreteStateSpace(0.9 * np.eye(N_TAPS), np.ones((N_TAPS, 1)),
                                         np.ones((1, N_TAPS)), [[1.0]], Ts=TS))
        d.connect("c.y", "taps.u")
    return d


def pair(run, **kw):
    base = run(plant(False, **kw).build(), breakpoints=HITS, log_dt=0.05)
    taps = run(plant(True, **kw).build(), breakpoints=(), log_dt=0.05)
    return base, taps


def same_steps(base, taps) -> None:
    assert taps.meta["n_steps"] == base.meta["n_steps"]
    assert taps.meta["n_rhs"] == base.meta["n_rhs"]
    np.testing.assert_allclose(taps["p.y"], base["p.y"], rtol=0, atol=1e-13)


@pytest.mark.parametrize("solver", ["RK45", "DOP853"])
def test_scipy_solvers_plain(solver):
    same_steps(*pair(lambda m, **k: bs.simulate(m, T_END, solver=solver, rtol=1e-8,
                                                atol=1e-10, fast=False, **k)))


@pytest.mark.parametrize("solver", ["RK45", "RK23"])
def test_compiled(solver):
    # RK45: the compiled loop (masked norm); RK23: scipy on the compiled right-hand side
    same_steps(*pair(lambda m, **k: bs.simulate(m, T_END, solver=solver, rtol=1e-8,
                                                atol=1e-10, fast=True, **k)))


def test_batched():
    def run(m, **k):
        return simulate_batch(m, T_END, n=4, solver="RK45", rtol=1e-8, atol=1e-10,
                              fast=False, min_batch=2, **k)[0]
    base, taps = pair(run)
    same_steps(base, taps)


def test_event_loop():
    base, taps = pair(lambda m, **k: bs.simulate(m, T_END, solver="RK45", rtol=1e-8,
                                                 atol=1e-10, fast=False, **k), relay=True)
    same_steps(base, taps)
    assert taps.events == base.events and len(base.events) == 4


def test_the_implicit_solvers_jacobian_is_restricted_to_the_continuous_states():
    from scipy.sparse import csc_matrix

    J = np.arange(16.0).reshape(4, 4)
    part = continuous_part(np.array([0, 2]))
    X = np.array([1.0, 7.0, 3.0, 9.0])
    seen = []

    def jac(t, x):
        seen.append(x.copy())
        return csc_matrix(J)

    opts = part.jac({"jac": jac}, X)
    np.testing.assert_array_equal(opts["jac"](0.0, np.array([5.0, 6.0])).toarray(),
                                  [[0.0, 2.0], [8.0, 10.0]])
    np.testing.assert_array_equal(seen[0], [5.0, 7.0, 6.0, 9.0])  # the rest held from X
    np.testing.assert_array_equal(part.jac({"jac_sparsity": J > 4}, X)["jac_sparsity"],
                                  [[False, False], [True, True]])
    assert WHOLE.jac({"jac": jac}, X)["jac"] is jac
