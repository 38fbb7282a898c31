"""The discrete blocks against their exact recursions (the sampled P loop of issue #13, the
discrete LTI against python-control, the integrator, PID, delay and rate transition)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile
from blocksim.library import (
    LTI,
    Constant,
    DiscreteIntegrator,
    DiscretePID,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    Gain,
    RateTransition,
    Step,
    Sum,
    UnitDelay,
    ZeroOrderHold,
)
from blocksim.run.batch import simulate_batch

ROOT = Path(__file__).resolve().parents[2]
SAMPLED_P = ROOT / "diagrams" / "examples" / "sampled_p.toml"


def sampled_p_recursion(K: float, r: float, n: int, Ts: float = 0.1) -> np.ndarray:
    """y[k+1] = a y[k] + (1 - a) K (r - y[k]), a = exp(-Ts), from y[0] = 0."""
    a = math.exp(-Ts)
    y = np.zeros(n + 1)
    for k in range(n):
        y[k + 1] = a * y[k] + (1 - a) * K * (r - y[k])
    return y


@pytest.fixture(scope="module")
def sampled_p():
    return DiagramFile.read(SAMPLED_P).build()


SOLVERS = {"rk4": ({"solver": "rk4", "dt": 1e-3}, 1e-12),
           "RK45": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-14}, 1e-9)}


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
@pytest.mark.parametrize("solver", list(SOLVERS))
def test_sampled_p_equals_the_exact_recursion(sampled_p, solver, fast):
    kw, tol = SOLVERS[solver]
    res = bs.simulate(sampled_p, 5.0, log_dt=0.1, fast=fast, **kw)
    assert res.meta["fast_path"]["used"] is fast
    np.testing.assert_allclose(res.t, 0.1 * np.arange(51), rtol=0, atol=1e-12)
    exact = sampled_p_recursion(2.0, 1.0, 50)
    assert np.max(np.abs(res["plant.y"] - exact)) < tol
    # the hold: at each sample it holds the error of that sample (post-hit logging)
    assert np.max(np.abs(res["hold.y"] - (1.0 - exact))) < tol


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
@pytest.mark.parametrize("solver", list(SOLVERS))
def test_sampled_p_batched_equals_the_recursion_per_variant(sampled_p, solver, fast):
    kw, tol = SOLVERS[solver]
    K = np.array([0.5, 1.0, 2.0, 3.0])
    br = simulate_batch(sampled_p, 5.0, params={"gain.k": K}, log_dt=0.1, fast=fast,
                        min_batch=1, **kw)
    y = br.stack("plant.y")
    for j, k in enumerate(K):
        assert np.max(np.abs(y[j] - sampled_p_recursion(k, 1.0, 50))) < tol


def test_sampled_p_holds_between_samples(sampled_p):
    res = bs.simulate(sampled_p, 1.0, solver="rk4", dt=1e-3, log_dt=0.01)
    exact = sampled_p_recursion(2.0, 1.0, 10)
    k = np.floor(res.t / 0.1 + 1e-9).astype(int)
    np.testing.assert_allclose(res["hold.y"], 1.0 - exact[k], rtol=0, atol=1e-12)
    # and the plant between samples: y(t) = yk e^-(t-tk) + K (r - yk)(1 - e^-(t-tk))
    tau = res.t - 0.1 * k
    yk = exact[k]
    expected = yk * np.exp(-tau) + 2.0 * (1.0 - yk) * (1 - np.exp(-tau))
    np.testing.assert_allclose(res["plant.y"], expected, rtol=0, atol=1e-12)


def discrete_lti_loop(block) -> bs.Diagram:
    d = bs.Diagram("dlti")
    d.add("u", Step(t_step=0.0))
    d.add("sys", block)
    d.connect("u.y", "sys.u")
    return d


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
def test_lti_of_a_discrete_control_system_matches_forced_response(fast):
    control = pytest.importorskip("control")
    sys = control.tf([0.1], [1, -0.9], 0.01)
    block = LTI(sys)
    assert isinstance(block, DiscreteStateSpace)
    assert block.sample_time.period == 0.01
    res = bs.simulate(discrete_lti_loop(block), 1.0, solver="rk4", dt=1e-3, log_dt=0.01,
                      fast=fast)
    T = 0.01 * np.arange(101)
    ref = control.forced_response(sys, T, np.ones_like(T))
    np.testing.assert_allclose(res.t, T, rtol=0, atol=1e-12)
    assert np.max(np.abs(res["sys.y"] - np.ravel(ref.outputs))) < 1e-12


def test_discrete_mimo_state_space_matches_scipy_dlsim():
    from scipy.signal import dlsim

    A = np.array([[0.5, 0.2], [-0.1, 0.8]])
    B = np.array([[1.0, 0.0], [0.5, 1.0]])
    C = np.array([[1.0, 0.0], [1.0, -1.0], [0.0, 2.0]])
    D = np.array([[0.0, 0.1], [0.0, 0.0], [0.3, 0.0]])
    x0 = np.array([1.0, -1.0])
    d = bs.Diagram("mimo")
    d.add("u", bs.library.Expression(["sin(t)", "cos(3*t)"]))
    d.add("zoh", ZeroOrderHold(0.05, shape=2))
    d.add("sys", DiscreteStateSpace(A, B, C, D, Ts=0.05, x0=x0))
    d.connect("u.y", "zoh.u")
    d.connect("zoh.y", "sys.u")
    res = bs.simulate(d, 2.0, solver="rk4", dt=0.01, log_dt=0.05)
    t = 0.05 * np.arange(41)
    U = np.column_stack([np.sin(t), np.cos(3 * t)])
    _, y, _ = dlsim((A, B, C, D, 0.05), U, t=t, x0=x0)
    np.testing.assert_allclose(res["sys.y"], y, rtol=0, atol=1e-12)


def test_discrete_transfer_function_and_its_steady_state_start():
    from scipy.signal import dlsim

    num, den = [0.5, -0.2], [1.0, -1.2, 0.5]
    d = bs.Diagram("dtf")
    d.add("u", Constant(2.0))
    d.add("rest", DiscreteTransferFunction(num, den, Ts=0.1, u0=2.0))
    d.add("cold", DiscreteTransferFunction(num, den, Ts=0.1))
    d.connect("u.y", "rest.u")
    d.connect("u.y", "cold.u")
    res = bs.simulate(d, 3.0, solver="rk4", dt=0.01, log_dt=0.1)
    dc = sum(num) / sum(den)
    np.testing.assert_allclose(res["rest.y"], 2.0 * dc, rtol=0, atol=1e-12)
    _, y, = dlsim((num, den, 0.1), 2.0 * np.ones(31))[:2]
    np.testing.assert_allclose(res["cold.y"], np.ravel(y), rtol=0, atol=1e-12)


def test_discrete_transfer_function_refuses_a_non_causal_system():
    with pytest.raises(DiagramError, match="not be causal"):
        DiscreteTransferFunction([1.0, 0.0, 0.0], [1.0, 0.5], Ts=0.1)
    with pytest.raises(DiagramError, match="offset"):
        DiscreteTransferFunction([1.0], [1.0, 0.5], Ts=0.1, offset=0.2)


def test_lti_refuses_an_unspecified_sample_time_and_derivatives_of_a_discrete_system():
    control = pytest.importorskip("control")
    with pytest.raises(DiagramError, match="dt is True"):
        LTI(control.tf([1.0], [1.0, -0.5], True))
    with pytest.raises(DiagramError, match="n_derivatives"):
        LTI(control.tf([1.0], [1.0, -0.5], 0.1), n_derivatives=1)


def integrator_loop(**kw) -> bs.Diagram:
    d = bs.Diagram("dint")
    d.add("u", bs.library.Expression("2*cos(t)"))
    d.add("zoh", ZeroOrderHold(0.1))
    d.add("i", DiscreteIntegrator(0.1, **kw))
    d.connect("u.y", "zoh.u")
    d.connect("zoh.y", "i.u")
    return d


@pytest.mark.parametrize("method", ["forward", "backward"])
def test_discrete_integrator_with_limits_equals_its_recursion(method):
    lo, hi, gain, x0 = -0.5, 0.8, 1.5, 0.2
    res = bs.simulate(integrator_loop(method=method, gain=gain, lower=lo, upper=hi, x0=x0),
                      8.0, solver="rk4", dt=0.01, log_dt=0.1)
    u = 2 * np.cos(0.1 * np.arange(81))
    x, y = x0, np.zeros(81)
    for k in range(81):
        if method == "forward":
            y[k] = x
            x = min(max(x + gain * 0.1 * u[k], lo), hi)
        else:
            y[k] = min(max(x + gain * 0.1 * u[k], lo), hi)
            x = y[k]
    np.testing.assert_allclose(res["i.y"], y, rtol=0, atol=1e-12)
    assert y.max() == hi and y.min() == lo  # both limits were active


def test_unit_delay_gives_the_previous_sample_and_breaks_a_loop():
    # x[k+1] = 0.5 x[k] + 1 through a delay in a feedback loop (no algebraic loop)
    d = bs.Diagram("delay")
    d.add("one", Constant(1.0))
    d.add("sum", Sum("++"))
    d.add("half", Gain(0.5))
    d.add("z", UnitDelay(0.2, x0=4.0))
    d.connect("one.y", "sum.u1")
    d.connect("half.y", "sum.u2")
    d.connect("sum.y", "z.u")
    d.connect("z.y", "half.u")
    res = bs.simulate(d, 2.0, solver="rk4", dt=0.01, log_dt=0.2)
    x = [4.0]
    for _ in range(10):
        x.append(0.5 * x[-1] + 1.0)
    np.testing.assert_allclose(res["z.y"], x, rtol=0, atol=1e-14)


def pid_reference(e: np.ndarray, Ts: float, kp: float, ki: float, kd: float, N: float,
                  lo: float, hi: float, scheme: str, kb: float = 1.0) -> np.ndarray:
    """The PID recursion written out independently of the block."""
    I = f = 0.0
    out = np.zeros(e.size)
    for k, ek in enumerate(e):
        d = N * (kd * ek - f)
        v = kp * ek + I + d
        y = min(max(v, lo), hi)
        out[k] = y
        inc = Ts * ki * ek
        if scheme == "back_calculation":
            inc += Ts * kb * (y - v)
        elif scheme == "clamping" and y != v and np.sign(inc) == np.sign(v - y):
            inc = 0.0
        I += inc
        f += Ts * d
    return out


def pid_loop(**kw) -> bs.Diagram:
    d = bs.Diagram("pid")
    d.add("e", bs.library.Expression("1.5*sin(0.7*t) + 0.5"))
    d.add("pid", DiscretePID(0.05, **kw))
    d.connect("e.y", "pid.u")
    return d


def test_discrete_pid_unlimited_equals_its_z_transfer_function():
    from scipy.signal import dlsim

    Ts, kp, ki, kd, N = 0.05, 2.0, 1.5, 0.3, 10.0
    res = bs.simulate(pid_loop(kp=kp, ki=ki, kd=kd, N=N), 5.0, solver="rk4", dt=0.01,
                      log_dt=0.05)
    t = 0.05 * np.arange(101)
    e = 1.5 * np.sin(0.7 * t) + 0.5
    # kp + ki Ts / (z - 1) + kd N (z - 1) / (z - 1 + N Ts), each part through scipy
    _, yi = dlsim(([ki * Ts], [1.0, -1.0], Ts), e)[:2]
    _, yd = dlsim(([kd * N, -kd * N], [1.0, N * Ts - 1.0], Ts), e)[:2]
    np.testing.assert_allclose(res["pid.y"], kp * e + np.ravel(yi) + np.ravel(yd), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("scheme", ["none", "clamping", "back_calculation"])
def test_discrete_pid_anti_windup_equals_its_recursion(scheme):
    kw = dict(kp=1.0, ki=4.0, kd=0.1, N=10.0, lower=-0.5, upper=1.2, anti_windup=scheme,
              kb=3.0)
    res = bs.simulate(pid_loop(**kw), 10.0, solver="rk4", dt=0.01, log_dt=0.05)
    t = 0.05 * np.arange(201)
    e = 1.5 * np.sin(0.7 * t) + 0.5
    ref = pid_reference(e, 0.05, **{k: kw[k] for k in ("kp", "ki", "kd", "N")},
                        lo=-0.5, hi=1.2, scheme=scheme, kb=3.0)
    np.testing.assert_allclose(res["pid.y"], ref, rtol=0, atol=1e-12)
    assert np.any(ref == 1.2)  # the upper limit was reached ...
    # ... and with anti-windup the lower one too (without, the wound-up integrator holds the
    # output high)
    assert np.any(ref == -0.5) == (scheme != "none")


def test_anti_windup_shortens_the_saturated_stretch():
    kw = dict(kp=1.0, ki=4.0, lower=-0.5, upper=1.2)
    runs = {s: bs.simulate(pid_loop(anti_windup=s, kb=3.0, **kw), 10.0, solver="rk4",
                           dt=0.01, log_dt=0.05)["pid.y"] for s in
            ("none", "clamping", "back_calculation")}
    at_limit = {s: int(np.sum(np.abs(y - 1.2) < 1e-12)) for s, y in runs.items()}
    assert at_limit["clamping"] < at_limit["none"]
    assert at_limit["back_calculation"] < at_limit["none"]


def test_discrete_pid_refuses_an_unstable_filter_and_bad_limits():
    with pytest.raises(DiagramError, match="N Ts"):
        DiscretePID(0.1, kd=1.0, N=30.0)
    with pytest.raises(DiagramError, match="lower"):
        DiscretePID(0.1, lower=1.0, upper=0.0)
    with pytest.raises(DiagramError, match="anti_windup"):
        DiscretePID(0.1, anti_windup="clip")


def test_rate_transition_samples_fast_to_slow_and_holds_slow_to_fast():
    d = bs.Diagram("rates")
    d.add("clock", bs.library.Clock())
    d.add("fast", ZeroOrderHold(0.01))
    d.add("down", RateTransition(0.01, 0.05, offset_out=0.005))
    d.add("slow", UnitDelay(0.05, offset=0.005))
    d.add("up", RateTransition(0.05, 0.01, offset_in=0.005))
    d.connect("clock.y", "fast.u")
    d.connect("fast.y", "down.u")
    d.connect("down.y", "slow.u")
    d.connect("slow.y", "up.u")
    res = bs.simulate(d, 1.0, solver="rk4", dt=1e-3, log_dt=1e-3)
    t = res.t
    last_fast = np.floor(t / 0.01 + 1e-9) * 0.01
    np.testing.assert_allclose(res["fast.y"], last_fast, rtol=0, atol=1e-12)
    # the slow side samples the fast value at its own hits 0.005 + 0.05 k
    k = np.floor((t - 0.005) / 0.05 + 1e-9)
    slow_hit = 0.005 + 0.05 * k
    expected = np.where(k >= 0, np.floor(slow_hit / 0.01 + 1e-9) * 0.01, 0.0)
    np.testing.assert_allclose(res["down.y"], expected, rtol=0, atol=1e-12)
    # back to the fast rate: each fast hit holds the delay's current value
    j = np.floor(t / 0.01 + 1e-9) * 0.01
    kk = np.floor((j - 0.005) / 0.05 + 1e-9)
    prev = np.where(kk >= 1, np.floor((0.005 + 0.05 * (kk - 1)) / 0.01 + 1e-9) * 0.01, 0.0)
    np.testing.assert_allclose(res["up.y"], prev, rtol=0, atol=1e-12)


def test_rate_transition_refuses_periods_that_are_not_multiples():
    with pytest.raises(DiagramError, match="integer multiples"):
        RateTransition(0.01, 0.015)


def test_a_rate_transition_driven_at_another_rate_is_refused_at_build():
    d = bs.Diagram("mismatch")
    d.add("clock", bs.library.Clock())
    d.add("fast", ZeroOrderHold(0.02))
    d.add("down", RateTransition(0.01, 0.05))
    d.connect("clock.y", "fast.u")
    d.connect("fast.y", "down.u")
    with pytest.raises(DiagramError, match=r"'down' \(RateTransition\) declares its input at "
                                           r"discrete \(period 0.01 s.*'fast.y' drives it at "
                                           r"discrete \(period 0.02 s"):
        bs.compile_diagram(d)
    # a continuous driver is sampled (a hold): accepted
    ok = bs.Diagram("continuous_in")
    ok.add("clock", bs.library.Clock())
    ok.add("down", RateTransition(0.01, 0.05))
    ok.connect("clock.y", "down.u")
    res = bs.simulate(ok, 0.2, solver="rk4", dt=0.01, log_dt=0.05)
    np.testing.assert_allclose(res["down.y"], res.t, rtol=0, atol=1e-12)


def test_a_file_with_a_mismatched_rate_transition_is_bad_input(tmp_path, capsys):
    from blocksim import cli

    text = (ROOT / "diagrams" / "examples" / "two_rate.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('Ts_in = "${Ts_fast}"', "Ts_in = 0.025"))
    assert cli.main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "'rt' (RateTransition)" in err and "'sensor.y'" in err
