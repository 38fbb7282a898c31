"""TransportDelay and VariableDelay against their closed forms (a delayed sine, a delayed
vector with its initial history, a delay-differential loop by the method of steps, a
variable delay and its clipping), on the plain, compiled and batched paths, with RK4 and
RK45; the plan's live (not held) outputs; the refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial

import blocksim as bs
from blocksim.errors import DiagramError, SimulationError
from blocksim.library import (
    Expression,
    Gain,
    Integrator,
    Mux,
    Sine,
    TransportDelay,
    VariableDelay,
)
from blocksim.library.delay import default_period, ring_slots
from blocksim.run.batch import simulate_batch

RK4 = {"solver": "rk4", "dt": 1e-3}
RK45 = {"solver": "RK45", "rtol": 1e-10, "atol": 1e-12}
T_END = 2.5
#: the delayed loop's gain: x' = -K x(t - 1)
K = 0.5


def delays_diagram(Ts: float | None, Ts_loop: float | None = None) -> bs.Diagram:
    """sin t through a 0.05 s delay; (sin t, cos t) through a 0.3 s delay with the initial
    history (2, -1); x' = -K x(t - 1) with x = 1 before 0; sin t through a variable delay
    0.05 + 0.03 sin 2t, and through one of 0.1 + 0.2 sin t clipped to [0.02, 0.2].
    ``Ts``: the period of the sine's delay and of the first variable delay (``None``: the
    default), ``Ts_loop`` that of the loop's delay (the vector's and the clipped delay's: 0.01
    s)."""
    d = bs.Diagram("delays")
    d.add("s", Sine(1.0, 1.0))
    d.add("c", Sine(1.0, 1.0, math.pi / 2))
    d.add("td", TransportDelay(0.05, Ts=Ts))
    d.connect("s.y -> td.u")
    d.add("mux", Mux([1, 1]))
    d.connect("s.y -> mux.u1")
    d.connect("c.y -> mux.u2")
    d.add("hist", TransportDelay(0.3, Ts=0.01, initial=[2.0, -1.0]))
    d.connect("mux.y -> hist.u")
    d.add("x", Integrator(1.0))
    d.add("lag", TransportDelay(1.0, Ts=Ts_loop, initial=1.0))
    d.add("neg", Gain(-K))
    d.connect("x.y -> lag.u")
    d.connect("lag.y -> neg.u")
    d.connect("neg.y -> x.u")
    d.add("dv", Expression("0.05 + 0.03 * sin(2 * t)"))
    d.add("vd", VariableDelay(0.1, Ts=Ts, initial=0.5))
    d.connect("s.y -> vd.u")
    d.connect("dv.y -> vd.d")
    d.add("dc", Expression("0.1 + 0.2 * sin(t)"))
    d.add("vc", VariableDelay(0.2, Ts=0.01))
    d.connect("s.y -> vc.u")
    d.connect("dc.y -> vc.d")
    return d


@pytest.fixture(scope="module")
def fine():
    """The delays sampled at Ts = dt = 1e-3 (the fixed-step runs)."""
    return delays_diagram(1e-3, 0.01).build()


@pytest.fixture(scope="module")
def coarse():
    """The delays at their default period (0.01 s here; the adaptive runs)."""
    return delays_diagram(None).build()


def method_of_steps(t: np.ndarray, n: int = 4) -> np.ndarray:
    """x' = -K x(t - 1), x = 1 on [-1, 0]: on [k, k + 1], x(t) = x(k) - K int_k^t x(s - 1)
    ds."""
    pieces = [Polynomial([1.0])]  # the history, on [-1, 0]
    for k in range(n):
        prev = pieces[-1]
        shifted = prev(Polynomial([-1.0, 1.0]))  # x(s - 1) as a polynomial in s
        anti = K * shifted.integ()
        start = pieces[-1](k) if k else 1.0
        pieces.append(Polynomial([start + anti(k)]) - anti)
    out = np.empty_like(t)
    for i, ti in enumerate(t):
        out[i] = pieces[1 + min(int(math.floor(ti)), n - 1)](ti)
    return out


def delayed(t: np.ndarray, d: np.ndarray | float, f=np.sin, initial: float = 0.0
            ) -> np.ndarray:
    """f(t - d), ``initial`` while t - d < 0."""
    s = t - d
    return np.where(s >= -1e-12, f(s), initial)


def check_delays(res: bs.SimulationResult, tol_sine: float, tol_loop: float) -> None:
    """Every output of :func:`delays_diagram` against its closed form."""
    t = res.t
    assert np.max(np.abs(res["td.y"] - delayed(t, 0.05))) < tol_sine
    assert np.all(res["td.y"][t < 0.05 - 1e-9] == 0.0)
    hist = res["hist.y"]
    early = t < 0.3 - 1e-9
    assert np.all(hist[early] == [2.0, -1.0])  # the initial history, exactly
    assert np.max(np.abs(hist[~early, 0] - np.sin(t[~early] - 0.3))) < tol_sine
    assert np.max(np.abs(hist[~early, 1] - np.cos(t[~early] - 0.3))) < tol_sine
    assert np.max(np.abs(res["x.y"] - method_of_steps(t))) < tol_loop
    dv = 0.05 + 0.03 * np.sin(2 * t)
    assert np.max(np.abs(res["vd.y"] - delayed(t, dv, initial=0.5))) < tol_sine
    dc = np.clip(0.1 + 0.2 * np.sin(t), 0.02, 0.2)
    assert np.max(np.abs(res["vc.y"] - delayed(t, dc))) < tol_sine


@pytest.mark.parametrize(("model", "fast"), [("fine", False), ("coarse", False),
                                           ("coarse", True)],
                         ids=["Ts=dt-plain", "default-Ts-plain", "default-Ts-compiled"])
def test_delays_with_rk4_on_the_sample_grid_are_exact(request, model, fast):
    """The delays are whole numbers of dt: sin(t - 0.05) to 1e-9 (to round-off with
    Ts = dt; the default Ts = 0.01 s interpolates between its samples, 2.3e-10). The
    compiled runs share one model (one compile)."""
    m = request.getfixturevalue(model)
    res = bs.simulate(m, T_END, log_dt=1e-2, fast=fast, **RK4)
    assert res.meta["fast_path"]["used"] is fast
    check_delays(res, 1e-9, 1e-7)
    if model == "fine":
        t = res.t
        exact = np.where(t >= 0.05 - 1e-12, np.sin(np.round((t - 0.05) / 1e-3) * 1e-3), 0.0)
        assert np.max(np.abs(res["td.y"] - exact)) < 1e-15  # the input of 50 steps before


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
def test_delays_with_rk45_match_the_closed_forms(coarse, fast):
    res = bs.simulate(coarse, T_END, log_dt=1e-2 / 3, fast=fast, **RK45)
    assert res.meta["fast_path"]["used"] is fast
    check_delays(res, 1e-6, 1e-6)


@pytest.mark.parametrize(("model", "kw"), [("fine", RK4), ("coarse", RK45)],
                         ids=["rk4", "RK45"])
def test_delays_batched_equal_the_closed_forms_per_variant(request, model, kw):
    m = request.getfixturevalue(model)
    amps = np.array([1.0, 0.5, 2.0])
    br = simulate_batch(m, 1.2, params={"s.amplitude": amps}, log_dt=1e-2, min_batch=1, **kw)
    assert br.meta["failed"] == 0
    tol = 1e-9 if kw is RK4 else 1e-6
    for j, a in enumerate(amps):
        res = br.results[j]
        assert np.max(np.abs(res["td.y"] - a * delayed(res.t, 0.05))) < tol
        dv = 0.05 + 0.03 * np.sin(2 * res.t)
        want = delayed(res.t, dv, f=lambda s, a=a: a * np.sin(s), initial=0.5)
        assert np.max(np.abs(res["vd.y"] - want)) < tol
    one = bs.simulate(m, 1.2, params={"s.amplitude": amps[2]}, log_dt=1e-2, **kw)
    for name in ("td.y", "hist.y", "x.y", "vd.y", "vc.y"):
        np.testing.assert_allclose(br.results[2][name], one[name], rtol=0, atol=1e-12)


def test_a_delay_outputs_live_values_without_held_storage(fine):
    lay, plan = fine.layout, fine.plan
    li = lay.leaf_index["td"]
    assert lay.leaf_live[li] and lay.leaf_held[li] is None
    assert not any(n.startswith("td.") and n.endswith("(held)") for n in lay.state_names)
    step = next(s for s in plan.output_steps if s.leaf == li)
    assert step.kernel is TransportDelay.outputs_into and step.rate >= 0
    hit = next(h for h in plan.hit_steps if h.step.leaf == li)
    assert hit.rate == -1 and hit.held is None and hit.latch == ()
    assert any(u.leaf == li for u in plan.update_steps)
    # only logged here; the loop's delay feeds a derivative (its output in the rhs)
    assert not step.in_rhs
    lag = lay.leaf_index["lag"]
    assert next(s for s in plan.output_steps if s.leaf == lag).in_rhs
    # between samples the output moves with t (a held output would not)
    res = bs.simulate(fine, 0.2, solver="rk4", dt=2.5e-4, log_dt=2.5e-4)
    y = res["td.y"][res.t > 0.1]
    assert np.all(np.diff(y) > 0)


def test_the_default_period_divides_the_delay():
    assert default_period(0.05) == pytest.approx(0.01)
    assert default_period(0.015) == pytest.approx(0.0075)  # at most delay / 2
    assert default_period(100.0) == pytest.approx(100.0 / 1024)
    b = TransportDelay(0.05)
    assert b.sample_time.period == pytest.approx(0.01)
    assert b.n_states == 2 + ring_slots(0.05, 0.01)


def test_a_delay_below_two_periods_is_refused():
    with pytest.raises(DiagramError, match=r"TransportDelay: the delay 0\.05 s must be at "
                                           r"least 2 Ts"):
        TransportDelay(0.05, Ts=0.03)
    with pytest.raises(DiagramError, match=r"VariableDelay: max_delay 0\.01 s must be at least"):
        VariableDelay(0.01, Ts=0.01)
    with pytest.raises(DiagramError, match="max_delay 0.01 is below the delay"):
        TransportDelay(0.05, max_delay=0.01)
    with pytest.raises(DiagramError, match="initial"):
        TransportDelay(0.05, initial=[1.0, 2.0], shape=3)


def test_a_delay_that_is_not_a_whole_number_of_samples_is_a_breakpoint():
    d = bs.Diagram("bp")
    d.add("s", Sine())
    d.add("td", TransportDelay(0.05, Ts=0.02, initial=3.0))
    d.connect("s.y -> td.u")
    m = d.build()
    assert 0.05 in m.breakpoints()
    res = bs.simulate(m, 0.2, solver="RK45", log_dt=1e-3, rtol=1e-10, atol=1e-12)
    t = res.t
    assert np.all(res["td.y"][t < 0.05 - 1e-12] == 3.0)
    assert np.max(np.abs(res["td.y"] - delayed(t, 0.05, initial=3.0))) < 1e-6


def test_a_run_time_delay_beyond_the_buffer_is_a_named_failure():
    d = bs.Diagram("long")
    d.add("s", Sine())
    d.add("td", TransportDelay(0.05, Ts=0.01, max_delay=0.1))
    d.add("k", Gain(1.0))
    d.connect("s.y -> td.u")
    d.connect("td.y -> k.u")
    m = d.build()
    ok = bs.simulate(m, 0.5, params={"td.delay": 0.08}, solver="rk4", dt=1e-3, log_dt=1e-2)
    assert np.max(np.abs(ok["td.y"] - delayed(ok.t, 0.08))) < 1e-9
    with pytest.raises(SimulationError, match=r"(?s)'td'.*outside \[2 Ts, max_delay\]"):
        bs.simulate(m, 0.5, params={"td.delay": 0.2}, solver="rk4", dt=1e-3)
    with pytest.raises(DiagramError, match="sample time of block 'td'"):
        bs.simulate(m, 0.5, params={"td.Ts": 0.02})


def test_check_block_passes_on_a_filled_history():
    import warnings

    from blocksim.testing import check_block

    for b in (TransportDelay(0.05, Ts=0.01, initial=[0.5, -1.0]),
              VariableDelay(0.2, Ts=0.02, initial=0.3)):
        m = b.output_size()
        n = (b.n_states - 2) // m
        rng = np.random.default_rng(1)
        x = np.concatenate([[n + 7.0, 0.0], rng.standard_normal(n * m)])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_block(b, x_nominal=x, x_scale=np.r_[0.0, 0.0, np.ones(n * m)],
                        t_range=(0.3, 0.4), u_nominal={"d": 0.1} if "d" in b.input_ports
                        else None, u_scale=0.05)


LOOP_TOML = """\
wires = ["x.y -> lag.u", "lag.y -> neg.u", "neg.y -> x.u"]

[diagram]
name = "delayed_loop"

[parameters]
Ts = 0.01

[blocks.x]
type = "Integrator"
x0 = 1.0

[blocks.lag]
type = "TransportDelay"
delay = 1.0
Ts = "${Ts}"
initial = 1.0

[blocks.neg]
type = "Gain"
k = -0.5

[solver]
method = "rk4"
dt = 0.01
t_end = 2.5
"""


def test_delays_are_usable_from_a_diagram_file(tmp_path):
    from blocksim.cli.main import main
    from blocksim.files import load_diagram

    path = tmp_path / "loop.toml"
    path.write_text(LOOP_TOML)
    res = bs.simulate(load_diagram(path), 2.5, solver="rk4", dt=0.01, log_dt=0.01)
    assert np.max(np.abs(res["x.y"] - method_of_steps(res.t))) < 1e-7
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text(LOOP_TOML.replace("Ts = 0.01", "Ts = 0.6"))
    with pytest.raises(DiagramError) as err:
        load_diagram(bad).build()
    text = str(err.value)
    assert "bad.toml" in text and "lag" in text and "at least 2 Ts" in text
    assert main(["run", str(bad), "--out", str(tmp_path / "out2")]) == 2


def test_the_interpolation_is_lagrange_on_the_stored_samples_and_exact_at_them():
    from scipy.interpolate import lagrange

    from blocksim.library.delay import P_DL_INITIAL, history_at

    b = TransportDelay(0.05, Ts=0.01)
    n = b.n_states - 2
    rng = np.random.default_rng(3)
    vals = rng.standard_normal(200)
    p, y = b.param_vector(), np.zeros(1)
    times = np.concatenate([0.05 + 0.01 * np.arange(140), rng.uniform(0.05, 1.5, 200)])
    for t in times:
        newest = int(math.floor(t / 0.01 + 1e-9))  # the hits so far, the ring as a run has it
        x = np.zeros(2 + n)
        x[0] = newest + 1
        for i in range(max(0, newest - n + 1), newest + 1):
            x[2 + i % n] = vals[i]
        history_at(t, x, p, 0.05, 0.01, P_DL_INITIAL, y)
        s = (t - 0.05) / 0.01
        if abs(s - round(s)) < 1e-9:
            assert y[0] == vals[round(s)]  # a sample point: that sample, exactly
            continue
        lo = max(min(math.ceil(s) + 1, newest) - 3, 0)  # two samples on each side
        idx = np.arange(lo, min(lo + 4, newest + 1))
        want = lagrange((idx - lo).astype(float), vals[idx])(s - lo)
        assert abs(y[0] - want) < 1e-12


def test_the_inlined_plan_touches_only_the_states_it_reads(fine):
    """A delay's buffer is hundreds of states with zero derivative: the inlined plain path
    reads the few states its inlined kernels use and fills dX with zeros, instead of
    unpacking and packing every state per call; the values are the reference backend's,
    bit for bit."""
    from blocksim.backends.inlined import generate_inlined
    from blocksim.backends.python import generate_python

    code = generate_inlined(fine.plan, "delays", fine.P)
    rhs_src = code.source.split("def rhs(")[1].split("def rhs_new(")[0]
    n = fine.n_states
    assert n > 300 and f"x{n - 1}" not in rhs_src and "dX.fill(0.0)" in rhs_src
    fast, ref = code.bind(fine.P.copy()), generate_python(fine.plan, "delays").bind(
        fine.P.copy())
    res = bs.simulate(fine, 0.4, solver="rk4", dt=1e-3, log_dt=0.1)
    for t, X in zip(res.t, res.X, strict=True):
        want = ref.rhs_into(t, X, np.zeros(n)).copy()
        assert np.array_equal(fast.rhs_into(t, X, np.full(n, 7.0)), want)
        assert np.array_equal(fast.rhs(t, X), want)
        assert np.array_equal(fast.outputs(t, X), ref.outputs(t, X))


def test_one_file_parameter_sets_the_step_and_the_delays_period(tmp_path):
    """``Ts = "${dt}"`` in the block and ``dt = "${dt}"`` in ``[solver]``: the hits fall on
    the grid, and ``--set dt=...`` changes both."""
    from blocksim.cli.main import main
    from blocksim.files import load_diagram

    path = tmp_path / "ts_dt.toml"
    path.write_text(LOOP_TOML.replace("Ts = 0.01", "dt = 0.005").replace(
        'Ts = "${Ts}"', 'Ts = "${dt}"').replace("dt = 0.01", 'dt = "${dt}"'))
    for dt in (0.005, 0.002):
        d = load_diagram(path, overrides={"dt": dt})
        assert d.meta["solver"].dt == dt
        assert d.build().plan.rates[0].period == dt
    assert main(["run", str(path), "--set", "dt=0.002", "--out", str(tmp_path / "o")]) == 0
