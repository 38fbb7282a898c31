"""The implicit solvers on a diagram with discrete blocks: the Jacobian handed to Radau, BDF
and LSODA takes a discrete leaf's held outputs (identity, no input) and the zero derivatives
of its states from the engine, not from the block's own jacobian(), which describes its live
outputs and has other sizes (an IndexError before)."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.analysis.jacobian import jacobian_pattern
from blocksim.library import DiscreteStateSpace, Gain, Integrator


def decay_with_filter(n: int = 20) -> bs.Diagram:
    d = bs.Diagram("decay_filter")
    d.add("i", Integrator(x0=1.0))
    d.add("k", Gain(-1.0))
    d.connect_all(["i.y -> k.u", "k.y -> i.u"])
    d.add("f", DiscreteStateSpace(np.eye(n) * 0.5, np.ones((n, 1)), np.ones((1, n)),
                                  np.zeros((1, 1)), Ts=0.01))
    d.add("g", Gain(2.0))
    d.connect_all(["i.y -> f.u", "f.y -> g.u"])
    return d


@pytest.mark.parametrize("solver", ["Radau", "BDF", "LSODA"])
def test_implicit_solvers_run_a_diagram_with_discrete_states(solver):
    model = decay_with_filter().build()
    ref = bs.simulate(model, 0.1, solver="RK45", rtol=1e-10, atol=1e-12, fast=False)
    r = bs.simulate(model, 0.1, solver=solver, rtol=1e-10, atol=1e-12, fast=False)
    assert abs(r["i.y"][-1] - np.exp(-0.1)) < 1e-8
    np.testing.assert_allclose(r["g.y"], ref["g.y"], rtol=1e-5, atol=1e-8)


def test_the_pattern_couples_only_the_continuous_state():
    model = decay_with_filter().build()
    P = jacobian_pattern(model.plan)
    i = model.state_slices["i"].start
    assert P[i, i] and P.sum() == 1
