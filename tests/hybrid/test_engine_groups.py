"""Continuous subsystems and blocks run at a sample time: inputs sampled, states advanced once
per period by Euler or RK4 (the group's own signals re-evaluated at every stage), outputs
held; on the plain, compiled and batched paths, from Python and from files."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import load_diagram
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import discrete
from blocksim.run.batch import simulate_batch


class Ramp(Block):
    """``y = t`` (the outside signal the sampled group reads)."""

    def __init__(self):
        super().__init__(outputs={"y": Port(reads=())})

    @staticmethod
    def outputs(t, x, u, p):
        return (t,)


class Integ(Block):
    """``x' = u``, ``y = x``."""

    scalar_kernel = True

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0],)


class Affine(Block):
    """``y = a u1 + u2`` (feedthrough inside the group)."""

    scalar_kernel = True

    def __init__(self, a: float):
        super().__init__(inputs={"u1": Port(), "u2": Port()}, outputs={"y": Port()},
                         params={"a": a})

    @staticmethod
    def outputs(t, x, u, p):
        return (p[0] * u[0] + u[1],)


class Counter(Block):
    def __init__(self, Ts: float):
        super().__init__(outputs={"y": Port(reads=())}, n_states=1)
        self.sample_time = discrete(Ts)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def update(t, x, u, p):
        return (x[0] + 1.0,)


LAM, T = -2.0, 0.1


def lag_group(method: str = "rk4", period: float = T) -> bs.Diagram:
    """x' = LAM x + u inside a subsystem run at ``period``, u = t sampled from outside."""
    sub = bs.Diagram("lag")
    sub.add("i", Integ())
    sub.add("f", Affine(LAM))
    sub.connect("i.y", "f.u1")
    sub.connect("f.y", "i.u")
    sub.expose_input("u", "f.u2")
    sub.expose_output("y", "i.y")
    sub.run_at(period, method)
    d = bs.Diagram("sampled_lag")
    d.add("ramp", Ramp())
    d.add("ctrl", sub)
    d.connect("ramp.y", "ctrl.u")
    return d


def recursion(method: str, n: int) -> np.ndarray:
    """One Euler or RK4 step of x' = LAM x + u_k per period, u_k = t_k."""
    z = LAM * T
    if method == "euler":
        R, S = 1 + z, T
    else:
        R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
        S = T * (1 + z / 2 + z**2 / 6 + z**3 / 24)
    x = [0.0]
    for k in range(n):
        x.append(R * x[-1] + S * (k * T))
    return np.array(x)


@pytest.mark.parametrize("method", ["rk4", "euler"])
@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("solver", ["rk4", "RK45"])
def test_a_sampled_subsystem_steps_once_per_period(method, fast, solver):
    r = bs.simulate(lag_group(method), 2.0, solver=solver, dt=0.01, log_dt=T, fast=fast)
    rec = recursion(method, 21)
    # logged after each hit: the state has taken that hit's step ...
    np.testing.assert_allclose(r.X[:, r.state_names.index("ctrl.i.x[0]")], rec[1:], rtol=0,
                               atol=1e-12)
    # ... and the held output is the value latched at the hit (the state before the step)
    np.testing.assert_allclose(r["ctrl.y"], rec[:-1], rtol=0, atol=1e-12)


def test_a_sampled_subsystem_batched_equals_single_runs():
    m = lag_group().build()
    b = simulate_batch(m, 1.0, params={"ctrl.f.a": np.linspace(-3, -1, 4)}, solver="rk4",
                       dt=0.01, log_dt=T, fast=False, min_batch=1)
    assert b.meta["path"] == "plain-batched"
    one = bs.simulate(m, 1.0, params={"ctrl.f.a": -3.0}, solver="rk4", dt=0.01, log_dt=T,
                      fast=False)
    np.testing.assert_allclose(b[0].X, one.X, rtol=0, atol=1e-12)


def test_a_single_continuous_block_at_a_sample_time():
    d = bs.Diagram("one")
    d.add("ramp", Ramp())
    blk = d.add("i", Integ())
    blk.sample_time = discrete(T)
    blk.sample_method = "euler"
    d.connect("ramp.y", "i.u")
    m = d.build()
    assert [g.name for g in m.plan.groups] == ["i"]
    r = bs.simulate(m, 1.0, solver="rk4", dt=0.01, log_dt=T, fast=False)
    want = np.cumsum(T * T * np.arange(11))  # after the hit at t_k: sum of T u_j, j <= k
    np.testing.assert_allclose(r.X[:, 0], want, rtol=0, atol=1e-12)


def test_a_discrete_block_inside_keeps_its_rate_if_a_multiple():
    sub = bs.Diagram("sub")
    sub.add("c", Counter(0.2))
    sub.add("i", Integ())
    sub.connect("c.y", "i.u")
    sub.expose_output("y", "i.y")
    sub.run_at(0.1)
    d = bs.Diagram("nested")
    d.add("s", sub)
    m = d.build()
    assert sorted(r.period for r in m.plan.rates) == [0.1, 0.2]
    bad = bs.Diagram("sub2")
    bad.add("c", Counter(0.15))
    bad.run_at(0.1)
    d2 = bs.Diagram("nested2")
    d2.add("s", bad)
    with pytest.raises(DiagramError, match="'s.c' runs at period 0.15 s inside the subsystem "
                                           "'s' run at period 0.1 s"):
        d2.build()


def test_a_file_subsystem_with_sample_time(tmp_path):
    text = """
wires = ["ramp.y -> ctrl.u"]
[diagram]
name = "filed"
[blocks.ramp]
type = "Clock"
[blocks.ctrl]
type = "subsystem"
use = "lag"
sample_time = [0.1, 0.0]
method = "euler"
[subsystems.lag]
inputs = { u = ["i.u"] }
outputs = { y = "i.y" }
[subsystems.lag.blocks.i]
type = "Integrator"
"""
    path = tmp_path / "filed.toml"
    path.write_text(text)
    m = load_diagram(path).build()
    assert [(g.name, g.method, g.period) for g in m.plan.groups] == [("ctrl", "euler", 0.1)]
    path.write_text(text.replace('method = "euler"', 'method = "heun"'))
    with pytest.raises(DiagramError, match=r"filed.toml.*\[blocks.ctrl\].*unknown method "
                                           r"'heun'"):
        load_diagram(path)
