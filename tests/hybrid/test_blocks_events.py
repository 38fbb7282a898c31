"""The event-based blocks against their analytic answers: the limited and the resettable
integrator, the relay with hysteresis, the threshold switch and the bouncing ball (issue #13),
on the plain, compiled and batched paths, fixed-step and adaptive."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile
from blocksim.library import Clock, Constant, Expression, Integrator, Relay, Switch
from blocksim.library.continuous import LimitedIntegrator
from blocksim.run.batch import simulate_batch

ROOT = Path(__file__).resolve().parents[2]
BALL = ROOT / "diagrams" / "examples" / "bouncing_ball.toml"
PI = math.pi
TOL = 1e-9

PATHS = {
    "rk4-plain": ({"solver": "rk4", "dt": 2e-3}, False),
    "RK45-plain": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, False),
    "rk4-compiled": ({"solver": "rk4", "dt": 2e-3}, True),
    "RK45-compiled": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, True),
}


def events_of(res) -> list[tuple[float, str, str]]:
    """The run's events as ``(t, block, guard)``."""
    return [(float(t), str(b), str(g)) for t, b, g in res.events]


def run(diagram, t_end, path, log_dt=0.01, **extra):
    kw, fast = PATHS[path]
    res = bs.simulate(diagram, t_end, log_dt=log_dt, fast=fast, **kw, **extra)
    assert res.meta["fast_path"]["used"] is fast
    return res


# -- the limited integrator: x' = cos t within [-0.5, 0.5] --------------------------------------
def limited_exact(t: np.ndarray) -> np.ndarray:
    """sin t up to pi/6, then held at 0.5 until cos t turns negative at pi/2; from there a
    period of 2 pi: down to -0.5 at pi, held to 3 pi/2, up to 0.5 at 2 pi, held to 5 pi/2."""
    out = np.empty_like(t)
    for i, ti in enumerate(t):
        if ti < PI / 6:
            out[i] = math.sin(ti)
        elif ti < PI / 2:
            out[i] = 0.5
        else:
            s = (ti - PI / 2) % (2 * PI)
            if s < PI / 2:
                out[i] = math.sin(ti) - 0.5
            elif s < PI:
                out[i] = -0.5
            elif s < 3 * PI / 2:
                out[i] = math.sin(ti) + 0.5
            else:
                out[i] = 0.5
    return out


def limited_diagram() -> bs.Diagram:
    d = bs.Diagram("limited")
    d.add("u", Expression("cos(t)"))
    d.add("i", Integrator(0.0, lower=-0.5, upper=0.5))
    d.connect("u.y", "i.u")
    return d


@pytest.mark.parametrize("path", list(PATHS))
def test_limited_integrator_holds_at_its_bounds(path):
    res = run(limited_diagram(), 8.0, path)
    assert np.max(np.abs(res["i.y"] - limited_exact(res.t))) < TOL
    ev = events_of(res)
    expected = [(PI / 6, "upper"), (PI / 2, "release"), (PI, "lower"), (3 * PI / 2, "release"),
                (2 * PI, "upper"), (5 * PI / 2, "release")]
    assert [g for _, _, g in ev] == [g for _, g in expected]
    assert all(b == "i" for _, b, _ in ev)
    np.testing.assert_allclose([t for t, _, _ in ev], [t for t, _ in expected], rtol=0,
                               atol=TOL)


@pytest.mark.parametrize("path", list(PATHS))
def test_limited_integrator_starting_at_a_bound_holds_there(path):
    # x0 = upper with u = 1 - t pushing outward: held until t = 1, then x = 1 - (t - 1)^2 / 2
    # down to the lower bound -0.2 at t = 1 + sqrt(2.4), held there (u < 0) to the end
    d = bs.Diagram("at_bound")
    d.add("u", Expression("1 - t"))
    d.add("i", Integrator(1.0, lower=-0.2, upper=1.0))
    d.connect("u.y", "i.u")
    res = run(d, 3.0, path)
    t_low = 1.0 + math.sqrt(2.4)
    exact = np.where(res.t < 1.0, 1.0, np.where(res.t < t_low, 1.0 - (res.t - 1.0) ** 2 / 2,
                                                 -0.2))
    assert np.max(np.abs(res["i.y"] - exact)) < TOL
    ev = events_of(res)
    assert [g for _, _, g in ev] == ["release", "lower"]
    np.testing.assert_allclose([t for t, _, _ in ev], [1.0, t_low], rtol=0, atol=TOL)


def test_plain_integrator_is_unchanged_and_bad_limits_are_refused():
    plain = Integrator(1.0)
    assert type(plain) is Integrator and plain.n_states == 1 and plain.n_guards == 0
    assert type(Integrator(0.0, upper=1.0)) is LimitedIntegrator
    with pytest.raises(DiagramError, match="outside"):
        Integrator(2.0, lower=-1.0, upper=1.0)
    with pytest.raises(DiagramError, match="scalar"):
        Integrator([0.0, 0.0], upper=1.0)
    with pytest.raises(DiagramError, match="reset"):
        Integrator(0.0, reset="up")


# -- the resettable integrator ----------------------------------------------------------------
def resettable_diagram(value_input: bool) -> bs.Diagram:
    d = bs.Diagram("resettable")
    d.add("one", Constant(1.0))
    d.add("r", Expression("sin(pi*t - 0.5)"))  # rising through 0 at t = 0.5/pi + 2 n
    d.add("i", Integrator(0.25, reset="rising", reset_value_input=value_input))
    d.connect("one.y", "i.u")
    d.connect("r.y", "i.reset")
    if value_input:
        d.add("clock", Clock())
        d.connect("clock.y", "i.reset_value")  # reset to the time of the reset
    return d


@pytest.mark.parametrize("value_input", [False, True], ids=["to-x0", "to-input"])
@pytest.mark.parametrize("path", list(PATHS))
def test_resettable_integrator_restarts_at_each_rising_edge(path, value_input):
    res = run(resettable_diagram(value_input), 7.0, path)
    resets = 0.5 / PI + 2.0 * np.arange(4)
    last = np.array([resets[resets <= t].max() if np.any(resets <= t) else np.nan
                     for t in res.t])
    before = np.isnan(last)
    expected = np.where(before, 0.25 + res.t,
                        (last if value_input else 0.25) + (res.t - np.nan_to_num(last)))
    assert np.max(np.abs(res["i.y"] - expected)) < TOL
    ev = events_of(res)
    assert [g for _, _, g in ev] == ["reset"] * 4
    np.testing.assert_allclose([t for t, _, _ in ev], resets, rtol=0, atol=TOL)


# -- the relay and the switch -------------------------------------------------------------------
def relay_diagram() -> bs.Diagram:
    d = bs.Diagram("relay")
    d.add("u", Expression("sin(t)"))
    d.add("relay", Relay(on_point=0.5, off_point=-0.5, on_value=2.0, off_value=-1.0))
    d.add("area", Integrator(0.0))
    d.connect("u.y", "relay.u")
    d.connect("relay.y", "area.u")
    return d


def relay_exact(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """On (2) from pi/6 + 2 pi n to 7 pi/6 + 2 pi n, off (-1) otherwise; and its integral."""
    on_t = PI / 6 + 2 * PI * np.arange(3)
    off_t = 7 * PI / 6 + 2 * PI * np.arange(3)
    y = np.full_like(t, -1.0)
    area = -t.copy()
    for a, b in zip(on_t, off_t):
        y[(t >= a) & (t < b)] = 2.0
        area += 3.0 * np.clip(t - a, 0.0, b - a)
    return y, area


@pytest.mark.parametrize("path", list(PATHS))
def test_relay_switches_with_hysteresis(path):
    res = run(relay_diagram(), 12.0, path)
    y, area = relay_exact(res.t)
    near = np.min(np.abs(res.t[:, None] - np.array([PI / 6, 7 * PI / 6, 2 * PI + PI / 6,
                                                       2 * PI + 7 * PI / 6])), axis=1) < 1e-6
    np.testing.assert_array_equal(res["relay.y"][~near], y[~near])
    assert np.max(np.abs(res["area.y"] - area)) < TOL
    ev = events_of(res)
    assert [g for _, _, g in ev] == ["on", "off", "on", "off"]
    np.testing.assert_allclose([t for t, _, _ in ev],
                               [PI / 6, 7 * PI / 6, 2 * PI + PI / 6, 2 * PI + 7 * PI / 6],
                               rtol=0, atol=TOL)


@pytest.mark.parametrize("path", ["RK45-plain", "rk4-compiled"])
def test_switch_selects_on_its_threshold(path):
    d = bs.Diagram("switch")
    d.add("a", Constant(1.0))
    d.add("b", Constant(-1.0))
    d.add("c", Expression("sin(t)"))
    d.add("sw", Switch(threshold=0.5, initial="u3"))
    d.add("area", Integrator(0.0))
    d.connect("a.y", "sw.u1")
    d.connect("c.y", "sw.u2")
    d.connect("b.y", "sw.u3")
    d.connect("sw.y", "area.u")
    res = run(d, 7.0, path)
    # u1 from pi/6 to 5 pi/6 (and from 2 pi + pi/6 on): the area is the difference of times
    t = res.t
    up = np.clip(t - PI / 6, 0, 4 * PI / 6) + np.clip(t - 2 * PI - PI / 6, 0, None)
    assert np.max(np.abs(res["area.y"] - (up - (t - up)))) < TOL
    assert [g for _, _, g in events_of(res)] == ["rising", "falling", "rising"]


# -- the bouncing ball --------------------------------------------------------------------------
H0, G, E = 10.0, 9.81, 0.8


def impacts(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed form: the first n impact times and rebound speeds."""
    v1 = math.sqrt(2 * G * H0)
    t = [math.sqrt(2 * H0 / G)]
    for k in range(1, n):
        t.append(t[-1] + 2 * E ** k * v1 / G)
    return np.array(t), v1 * E ** np.arange(1, n + 1)


@pytest.fixture(scope="module")
def ball():
    return DiagramFile.read(BALL).build()


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
def test_bouncing_ball_impacts_equal_the_closed_form(ball, fast):
    res = bs.simulate(ball, 12.0, solver="RK45", rtol=1e-12, atol=1e-12, log_dt=1e-3,
                      fast=fast)
    ev = [e for e in events_of(res) if e[1] == "v"]
    t_exact, v_exact = impacts(10)
    assert len(ev) >= 10
    t_ev = np.array([t for t, _, _ in ev[:10]])
    assert abs(t_ev[0] - math.sqrt(2 * H0 / G)) < 1e-9
    np.testing.assert_allclose(t_ev, t_exact, rtol=0, atol=1e-8)
    # the rebound speed: v is linear between impacts, v(t) = v_n - g (t - t_n)
    for n in range(10):
        i = np.searchsorted(res.t, t_ev[n], side="right") + 1
        v_n = res["v.y"][i] + G * (res.t[i] - t_ev[n])
        assert abs(v_n - v_exact[n]) < 1e-8, (n, v_n, v_exact[n])
    assert res["h.y"].min() > -1e-8  # never through the floor


def test_a_zeno_ball_ends_with_the_chattering_error(ball):
    with pytest.raises(bs.SimulationError, match="chatter") as info:
        bs.simulate(ball, 10.0, params={"rebound.k": 0.5}, solver="RK45", rtol=1e-10,
                    atol=1e-12, log_dt=0.01)
    assert "v" in str(info.value)


# -- batches with events: each variant alone, as its single run ---------------------------
RESETS = 0.5 / PI + 2.0 * np.arange(2)


def reset_exact(t: np.ndarray, value: float) -> np.ndarray:
    """The integrator of 1 from 0.25, reset to ``value`` at each rising edge (RESETS)."""
    last = np.array([RESETS[ti >= RESETS].max() if np.any(ti >= RESETS) else np.nan
                     for ti in t])
    return np.where(np.isnan(last), 0.25 + t, value + t - np.nan_to_num(last))


BATCH_CASES = {
    "limited": (limited_diagram, "i.upper", [0.5, 0.3], "i.y", lambda t, v: limited_exact(t)),
    "relay": (relay_diagram, "relay.on_value", [2.0, -4.0], "area.y",
              lambda t, v: relay_exact(t)[1]),
    "resettable": (lambda: resettable_diagram(False), "i.x0", [0.25, -1.0], "i.y",
                   reset_exact),
}


@pytest.mark.parametrize("case", list(BATCH_CASES))
@pytest.mark.parametrize("solver", ["rk4", "RK45"])
@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
def test_batches_with_events_equal_single_runs_and_the_closed_forms(fast, solver, case):
    kw = {"solver": "rk4", "dt": 2e-3} if solver == "rk4" else {"solver": "RK45",
                                                                "rtol": 1e-12, "atol": 1e-12}
    make, param, values, sig, exact = BATCH_CASES[case]
    d = make()
    br = simulate_batch(d, 3.5, params={param: np.array(values)}, log_dt=0.01, fast=fast,
                        **kw)
    for j, v in enumerate(values):
        single = bs.simulate(d, 3.5, params={param: v}, log_dt=0.01, fast=fast, **kw)
        np.testing.assert_array_equal(br[j][sig], single[sig])
        assert [e[2] for e in events_of(br[j])] == [e[2] for e in events_of(single)]
        if j == 0:  # the first variant is the one with the closed form
            assert np.max(np.abs(single[sig] - exact(single.t, v))) < TOL
