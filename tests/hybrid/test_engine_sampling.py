"""The hybrid-time engine: sample rates, held outputs, updates at exact hits, on every path.

The discrete blocks are written here (a counter, a time latch, a sampled P controller, a unit
delay), so these tests depend on the engine only, not on the library's blocks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError, SimulationError
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import CONSTANT, CONTINUOUS, discrete, parse_sample_time
from blocksim.run.batch import simulate_batch


class Counter(Block):
    """Counts its hits; its output is the number of hits before the current one."""

    scalar_kernel = True

    def __init__(self, Ts: float, offset: float = 0.0):
        super().__init__(outputs={"y": Port(reads=())}, n_states=1)
        self.sample_time = discrete(Ts, offset)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def update(t, x, u, p):
        return (x[0] + 1.0,)


class TimeLatch(Block):
    """Remembers the time of its last hit (state) and outputs the one before (held)."""

    def __init__(self, Ts: float, offset: float = 0.0):
        self.sample_time = discrete(Ts, offset)
        super().__init__(outputs={"y": Port(reads=())}, n_states=1, x0=[-1.0])

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def update_into(t, x, u, p, xn):
        xn[0] = t


class SampledP(Block):
    """``y[k] = K (r - u[k])``: a sampled proportional controller (feedthrough, no state)."""

    scalar_kernel = True

    def __init__(self, K: float, r: float, Ts: float):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()}, params={"K": K, "r": r})
        self.sample_time = discrete(Ts)

    @staticmethod
    def outputs(t, x, u, p):
        return (p[0] * (p[1] - u[0]),)


class Lag(Block):
    """``x' = (u - x) / tau``, ``y = x``: the continuous plant."""

    scalar_kernel = True

    def __init__(self, tau: float = 1.0):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1,
                         params={"tau": tau})

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return ((u[0] - x[0]) / p[0],)


class Delay(Block):
    """``y[k] = x[k]``, ``x[k+1] = u[k]``."""

    def __init__(self, Ts: float, offset: float = 0.0):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)
        self.sample_time = discrete(Ts, offset)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def update(t, x, u, p):
        return (u[0],)


class NaNAfter(Block):
    """A discrete block whose update gives NaN from ``t >= t_bad`` on."""

    def __init__(self, Ts: float, t_bad: float):
        super().__init__(outputs={"y": Port(reads=())}, n_states=1, params={"t_bad": t_bad})
        self.sample_time = discrete(Ts)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def update(t, x, u, p):
        return (math.nan if t >= p[0] - 1e-12 else x[0] + 1.0,)


def two_rate() -> bs.Diagram:
    d = bs.Diagram("two_rate")
    d.add("fast", Counter(0.01))
    d.add("slow", Counter(0.05, 0.005))
    d.add("tf", TimeLatch(0.01))
    d.add("ts", TimeLatch(0.05, 0.005))
    return d


def sampled_p(K: float = 2.0, Ts: float = 0.1) -> bs.Diagram:
    d = bs.Diagram("sampled_p")
    d.add("ctrl", SampledP(K, 1.0, Ts))
    d.add("plant", Lag())
    d.connect("ctrl.y", "plant.u")
    d.connect("plant.y", "ctrl.u")
    return d


def exact_p(K: float, Ts: float, n: int) -> np.ndarray:
    a = math.exp(-Ts)
    y = [0.0]
    for _ in range(n):
        y.append(a * y[-1] + (1 - a) * K * (1.0 - y[-1]))
    return np.array(y)


# -- the API --------------------------------------------------------------------------------------
def test_sample_time_values_and_refusals():
    assert discrete(0.01, 0.005).period == 0.01 and discrete(0.01).offset == 0.0
    assert parse_sample_time([0.05, 0.005], "f.toml") == discrete(0.05, 0.005)
    assert parse_sample_time(0.1, "f.toml") == discrete(0.1)
    assert parse_sample_time("continuous", "f") is CONTINUOUS
    assert parse_sample_time("constant", "f") is CONSTANT
    for bad, word in ((0.0, "positive"), (math.inf, "positive"), (-1, "positive")):
        with pytest.raises(DiagramError, match=word):
            discrete(bad)
    with pytest.raises(DiagramError, match=r"offset must be in \[0, period\)"):
        discrete(0.1, 0.1)
    with pytest.raises(DiagramError, match="f.toml, line 3.*sample time"):
        parse_sample_time("sometimes", "f.toml, line 3")


def test_a_discrete_block_without_update_is_refused_naming_it():
    class NoUpdate(Block):
        def __init__(self):
            super().__init__(outputs={"y": Port(reads=())}, n_states=1)
            self.sample_time = discrete(0.1)

    d = bs.Diagram("bad")
    d.add("lonely", NoUpdate())
    with pytest.raises(DiagramError, match="'lonely'.*no update kernel"):
        d.build()


def test_held_outputs_are_state_elements_named_and_marked():
    m = two_rate().build()
    assert m.state_names[-4:] == ["fast.y(held)", "slow.y(held)", "tf.y(held)", "ts.y(held)"]
    assert m.layout.held_mask.tolist() == [False] * 4 + [True] * 4
    assert m.state_slices["fast"] == slice(0, 1)
    assert [r.period for r in m.plan.rates] == [0.01, 0.05]


# -- every hit, on every path ---------------------------------------------------------------------
def _check_two_rate(t: np.ndarray, X: np.ndarray, names: list[str]) -> None:
    col = {n: i for i, n in enumerate(names)}
    for T, o, cnt, lat in ((0.01, 0.0, "fast.x[0]", "tf.x[0]"),
                           (0.05, 0.005, "slow.x[0]", "ts.x[0]")):
        k_last = np.floor((t - o) / T + 1e-9)  # index of the last hit at or before t
        np.testing.assert_array_equal(X[:, col[cnt]], np.maximum(k_last + 1, 0))
        expect = np.where(k_last >= 0, o + k_last * T, -1.0)
        np.testing.assert_allclose(X[:, col[lat]], expect, rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver", ["rk4", "RK45"])
@pytest.mark.parametrize("path", ["plain", "inlined", "compiled"])
def test_two_rate_logs_every_hit_over_10_s(path, solver):
    m = two_rate().build(inline=path == "inlined")
    # scipy's solvers restart at every hit (1,200 pieces in 10 s): 2 s keep the plain
    # adaptive runs fast; the compiled RK45 loop and every fixed-step path run the 10 s
    t_end = 2.0 if (solver == "RK45" and path != "compiled") else 10.0
    r = bs.simulate(m, t_end, solver=solver, dt=0.005, log_dt=0.005,
                    fast=path == "compiled")
    assert r.meta["fast_path"]["used"] == (path == "compiled")
    assert len(r.t) == round(t_end / 0.005) + 1
    _check_two_rate(r.t, r.X, m.state_names)
    # t_end is a hit of the fast rate: applied before the last sample
    assert r.X[-1, 0] == round(t_end / 0.01) + 1 and r.X[-1, 1] == round(t_end / 0.05)


def test_two_rate_batched_logs_every_hit():
    m = two_rate().build()
    b = simulate_batch(m, 2.0, n=4, solver="rk4", dt=0.005, log_dt=0.005, fast=False,
                       min_batch=1)
    assert b.meta["path"] == "plain-batched"
    for j in range(4):
        _check_two_rate(b[j].t, b[j].X, m.state_names)


# -- the sampled P loop: the exact recursion ------------------------------------------------------
@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize(("solver", "kw", "tol"), [
    ("rk4", {"dt": 1e-3}, 1e-12), ("RK45", {"rtol": 1e-12, "atol": 1e-12}, 1e-9)])
def test_sampled_p_control_equals_the_exact_recursion(fast, solver, kw, tol):
    r = bs.simulate(sampled_p(), 5.0, solver=solver, log_dt=0.1, fast=fast, **kw)
    np.testing.assert_allclose(r["plant.y"], exact_p(2.0, 0.1, 50), rtol=0, atol=tol)
    # the controller's logged output is the held value of the last hit (post-hit)
    np.testing.assert_allclose(r["ctrl.y"], 2.0 * (1.0 - r["plant.y"]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver", ["rk4", "RK45"])
def test_sampled_p_batched_equals_the_recursion_and_single_runs(solver):
    m = sampled_p().build()
    Ks = np.linspace(0.5, 2.0, 16)
    kw = {"dt": 1e-3} if solver == "rk4" else {"rtol": 1e-12, "atol": 1e-12}
    b = simulate_batch(m, 2.0, params={"ctrl.K": Ks}, solver=solver, log_dt=0.1, fast=False,
                       min_batch=1, **kw)
    assert b.meta["path"] == "plain-batched"
    tol = 1e-12 if solver == "rk4" else 1e-9
    for j, K in enumerate(Ks):
        np.testing.assert_allclose(b[j]["plant.y"], exact_p(K, 0.1, 20), rtol=0, atol=tol)
    if solver == "rk4":  # batch of 16 = 16 single runs
        for j in (0, 7, 15):
            one = bs.simulate(m, 2.0, solver=solver, log_dt=0.1, fast=False,
                              params={"ctrl.K": Ks[j]}, **kw)
            np.testing.assert_allclose(b[j].X, one.X, rtol=0, atol=1e-12)


# -- compiled = plain -----------------------------------------------------------------------------
def delay_loop() -> bs.Diagram:
    d = bs.Diagram("delay_loop")
    d.add("ctrl", SampledP(1.5, 1.0, 0.02))
    d.add("delay", Delay(0.02, 0.01))
    d.add("plant", Lag(0.3))
    d.connect("ctrl.y", "delay.u")
    d.connect("delay.y", "plant.u")
    d.connect("plant.y", "ctrl.u")
    return d


@pytest.mark.parametrize("solver", ["rk4", "euler", "RK45", "RK23"])
def test_compiled_equals_plain_on_hybrid_diagrams(solver):
    for d in (delay_loop(), sampled_p(3.0, 0.07)):
        m = d.build()
        kw = {"dt": 3e-3} if solver in ("rk4", "euler") else {"rtol": 1e-10, "atol": 1e-12}
        a = bs.simulate(m, 1.0, solver=solver, log_dt=0.01, fast=False, **kw)
        b = bs.simulate(m, 1.0, solver=solver, log_dt=0.01, fast=True, **kw)
        np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.Y, b.Y, rtol=0, atol=1e-12)


def test_a_period_not_a_multiple_of_dt_is_handled_exactly():
    # Ts = 0.07 with dt = 0.02: every hit becomes a grid point (a shorter step before it)
    r = bs.simulate(sampled_p(2.0, 0.07), 0.7, solver="rk4", dt=0.02, log_dt=0.07,
                    fast=False)
    a = math.exp(-0.07)
    y = [0.0]
    for _ in range(10):
        y.append(a * y[-1] + (1 - a) * 2.0 * (1.0 - y[-1]))
    np.testing.assert_allclose(r["plant.y"], y, rtol=0, atol=1e-7)  # RK4 at dt 0.02


# -- failures -------------------------------------------------------------------------------------
@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("solver", ["rk4", "RK45"])
def test_a_nan_from_an_update_names_the_block_and_time_and_keeps_the_result(fast, solver):
    d = bs.Diagram("nan_update")
    d.add("bad", NaNAfter(0.1, 0.3))
    d.add("plant", Lag())
    d.connect("bad.y", "plant.u")
    with pytest.raises(SimulationError) as info:
        bs.simulate(d, 1.0, solver=solver, log_dt=0.05, fast=fast)
    err = info.value
    assert err.block == "bad" and err.port == "update"
    assert err.time == pytest.approx(0.3, abs=1e-12)
    assert "'bad', update" in str(err)
    assert err.result is not None and err.result.t[-1] == pytest.approx(0.25)


def test_too_many_hits_are_refused_naming_the_block_and_period():
    d = bs.Diagram("fast_clock")
    d.add("clock", Counter(1e-7))
    with pytest.raises(DiagramError, match=r"block .clock.: sample period 1e-07 s.*1e\+08 "
                                           r"sample hits"):
        bs.simulate(d, 10.0, solver="RK45", fast=False)
