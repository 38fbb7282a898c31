"""Backlash against the play operator's closed form for a sine (event times included), and
the digital Sensor's effects each against its closed form, on the plain, compiled and
batched paths."""

from __future__ import annotations

import math

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import load_diagram
from blocksim.library import Backlash, Clock, Constant, Expression, Sensor
from blocksim.library.noise import gaussian
from blocksim.run.batch import simulate_batch

PI = math.pi
TOL = 1e-9
A, W = 1.0, 0.4  # the sine's amplitude, the dead band's width

PATHS = {
    "rk4-plain": ({"solver": "rk4", "dt": 2e-3}, False),
    "RK45-plain": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, False),
    "rk4-compiled": ({"solver": "rk4", "dt": 2e-3}, True),
    "RK45-compiled": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, True),
}


# -- Backlash: u = sin t, width 0.4, starting at 0 ------------------------------------------
def backlash_exact(t: np.ndarray) -> np.ndarray:
    """Up to the first peak ``max(0, u - w/2)``; then, half period by half period, held at
    ``+-(A - w/2)`` until the input drives the other edge: ``min(A - w/2, u + w/2)`` while
    falling, ``max(-(A - w/2), u - w/2)`` while rising."""
    u, h = A * np.sin(t), W / 2
    out = np.empty_like(t)
    for i, ti in enumerate(t):
        if ti < PI / 2:
            out[i] = max(0.0, u[i] - h)
        elif (ti - PI / 2) % (2 * PI) < PI:
            out[i] = min(A - h, u[i] + h)
        else:
            out[i] = max(-(A - h), u[i] - h)
    return out


def backlash_events(t_end: float) -> list[tuple[float, str]]:
    """Engaged upward at ``sin t = w/2`` first, released at each peak and trough, engaged
    downward at ``sin t = A - w`` after a peak, upward at ``sin t = -(A - w)`` after a
    trough."""
    h, c = W / 2, math.asin((A - W) / A)
    ev = [(math.asin(h / A), "engage_up")]
    for n in range(4):
        base = 2 * PI * n
        ev += [(base + PI / 2, "release"), (base + PI - c, "engage_down"),
               (base + 3 * PI / 2, "release"), (base + 2 * PI - c, "engage_up")]
    return [e for e in ev if e[0] <= t_end]


def backlash_diagram(y0: float = 0.0) -> bs.Diagram:
    d = bs.Diagram("backlash")
    d.add("u", Expression(f"{A} * sin(t)"))
    d.add("du", Expression(f"{A} * cos(t)"))
    d.add("b", Backlash(W, y0))
    d.connect("u.y", "b.u")
    d.connect("du.y", "b.du")
    return d


@pytest.mark.parametrize("path", list(PATHS))
def test_backlash_of_a_sine_is_the_play_operator(path):
    kw, fast = PATHS[path]
    res = bs.simulate(backlash_diagram(), 10.0, log_dt=0.01, fast=fast, **kw)
    assert res.meta["fast_path"]["used"] is fast
    assert np.max(np.abs(res["b.y"] - backlash_exact(res.t))) < TOL
    got = [(float(t), str(g)) for t, b, g in res.events]
    want = backlash_events(10.0)
    assert [g for _, g in got] == [g for _, g in want]
    assert max(abs(a - b) for (a, _), (b, _) in zip(got, want, strict=True)) < TOL


def test_backlash_holds_inside_the_band_and_its_jacobian_follows_the_mode():
    # a small sine inside the band around y0 = 0.3: never engaged, the output holds
    d = bs.Diagram("inside")
    d.add("u", Expression("0.3 + 0.1 * sin(t)"))
    d.add("du", Expression("0.1 * cos(t)"))
    d.add("b", Backlash(W, 0.3))
    d.connect("u.y", "b.u")
    d.connect("du.y", "b.du")
    res = bs.simulate(d, 5.0, solver="rk4", dt=1e-2, log_dt=0.1)
    np.testing.assert_array_equal(res["b.y"], np.full(res.t.size, 0.3))
    assert res.events == []
    b = Backlash(W, 0.3)
    p = np.array([W])
    free = b.jacobian(0.0, np.array([0.3, 0.0]), np.array([0.1, 1.0]), p)
    up = b.jacobian(0.0, np.array([0.3, 1.0]), np.array([0.9, 1.0]), p)
    np.testing.assert_array_equal(free["dy_dx"], [[1.0, 0.0]])
    np.testing.assert_array_equal(free["dy_du"], [[0.0, 0.0]])
    np.testing.assert_array_equal(up["dy_dx"], [[0.0, 0.0]])
    np.testing.assert_array_equal(up["dy_du"], [[1.0, 0.0]])


def test_backlash_bad_width_is_refused_in_python_and_in_a_file(tmp_path):
    with pytest.raises(DiagramError, match="width"):
        Backlash(0.0)
    with pytest.raises(DiagramError, match="width"):
        Backlash(math.nan)
    f = tmp_path / "bad.toml"
    f.write_text('[diagram]\nname = "bad"\n\n[blocks.b]\ntype = "Backlash"\nwidth = -1.0\n')
    with pytest.raises(DiagramError, match="width") as err:
        load_diagram(f)
    assert "bad.toml" in str(err.value)


# -- Sensor: one diagram (one compile) holding every effect --------------------------------
TS = 0.1  # the ramp sensors' period
G, B, Q, N, LO, HI, Y0 = 1.5, 0.25, 0.2, 3, -1.0, 3.0, -0.5
POWER, NTS, SEED = 0.02, 1e-3, 11  # the noisy sensor: variance power / Ts = 20
KW = {"solver": "rk4", "dt": NTS, "log_dt": NTS}


def sensor_diagram(seed: int = SEED, ramps: str = "ablf") -> bs.Diagram:
    """Sensors of the ramp ``u = t`` at 0.1 s (``a``: scale and bias; ``b``: + quantum;
    ``l``: + latency, limits and y0; ``f``: a falling ramp at its lower limit), those named
    in ``ramps``, and a noisy one ``n`` of ``u = 0`` at 1 ms."""
    sensors = {"a": {"gain": G, "bias": B}, "b": {"gain": G, "bias": B, "quantum": Q},
               "l": {"gain": G, "bias": B, "quantum": Q, "latency": N, "lower": LO,
                     "upper": HI, "y0": Y0},
               "f": {"gain": -G, "bias": B, "lower": LO}}
    d = bs.Diagram("sensors")
    d.add("c", Clock())
    d.add("z", Constant(0.0))
    for name in ramps:
        d.add(name, Sensor(TS, **sensors[name]))
        d.connect("c.y", f"{name}.u")
    d.add("n", Sensor(NTS, power=POWER, seed=seed, gain=2.0, bias=0.5))
    d.connect("z.y", "n.u")
    return d


@pytest.fixture(scope="module")
def compiled_run():
    pytest.importorskip("numba")
    # 100 s at 1 ms: 100,001 samples of the noisy sensor, each hit logged. Only the ramp
    # sensor with every effect: each Sensor is compiled on its own (the noise hash inlined),
    # and one is enough to show the compiled kernel equal to the plain one.
    return bs.simulate(sensor_diagram(ramps="l"), 100.0, fast=True, **KW)


@pytest.fixture(scope="module")
def plain_run():
    return bs.simulate(sensor_diagram(), 3.0, fast=False, **KW)


@pytest.mark.parametrize("which", ["plain", "compiled"])
def test_sensor_scale_bias_quantum_latency_and_limits_on_a_ramp(which, request):
    res = request.getfixturevalue(f"{which}_run")
    step = round(TS / NTS)
    tk = res.t[::step]  # the hit times (the clock's value at each hit)
    np.testing.assert_allclose(tk, TS * np.arange(tk.size), rtol=0, atol=1e-12)
    y = {name: res[f"{name}.y"][::step] for name in "ablf" if f"{name}.y" in res.signals}
    m = np.clip(Q * np.floor((G * tk + B) / Q + 0.5), LO, HI)
    np.testing.assert_array_equal(y["l"][:N], np.full(N, Y0))
    np.testing.assert_array_equal(y["l"][N:], m[:-N])
    assert y["l"].max() == HI  # the ramp reaches the upper limit
    i = np.arange(res.t.size)
    np.testing.assert_array_equal(res["l.y"], y["l"][i // step])  # held between the hits
    if which == "plain":
        np.testing.assert_array_equal(y["a"], G * tk + B)
        np.testing.assert_array_equal(y["b"], Q * np.floor((G * tk + B) / Q + 0.5))
        np.testing.assert_array_equal(y["f"], np.maximum(-G * tk + B, LO))


def test_sensor_sample_time_offset_and_hold():
    d = bs.Diagram("offset")
    d.add("c", Clock())
    d.add("s", Sensor(TS, 0.03, latency=1))
    d.connect("c.y", "s.u")
    res = bs.simulate(d, 0.5, solver="rk4", dt=0.01, log_dt=0.01)
    # hits at 0.03 + 0.1 k; y between hits k and k+1 is u(t_{k-1}) (latency 1), 0 before
    k = np.floor((res.t - 0.03) / TS + 1e-9)
    expected = np.where(k >= 1, 0.03 + (k - 1) * TS, 0.0)
    np.testing.assert_allclose(res["s.y"], expected, rtol=0, atol=1e-15)


def test_sensor_noise_is_the_seeded_sequence_with_variance_power_over_ts(compiled_run):
    y = compiled_run["n.y"] - 0.5
    assert y.size >= 100_000
    assert abs(float(np.var(y)) / (POWER / NTS) - 1.0) < 0.02
    sigma = math.sqrt(POWER / NTS)
    assert abs(float(np.mean(y))) < 5 * sigma / math.sqrt(y.size)
    head = sigma * np.array([gaussian(SEED, k, 0) for k in range(50)])
    np.testing.assert_array_equal(compiled_run["n.y"][:50], head + 0.5)


def test_sensor_one_seed_is_bit_identical_plain_compiled_and_batched_and_seeds_differ(
        plain_run, compiled_run):
    plain = plain_run["n.y"]
    for name in compiled_run.signals:
        np.testing.assert_array_equal(plain_run[name], compiled_run[name][:plain.size])
    seeds = np.array([11.0, 12.0, 13.0])
    rows = simulate_batch(sensor_diagram(), 3.0, params={"n.seed": seeds}, fast=False,
                          min_batch=1, **KW).stack("n.y")
    np.testing.assert_array_equal(rows[0], plain)
    assert not np.array_equal(rows[0], rows[1]) and not np.array_equal(rows[1], rows[2])
    # the seed varied as a run's parameter (as a campaign does) gives the batch's stream
    other = bs.simulate(sensor_diagram(), 3.0, params={"n.seed": 12.0}, fast=False, **KW)
    np.testing.assert_array_equal(other["n.y"], rows[1])
    # and a sensor built with that seed the same
    built = bs.simulate(sensor_diagram(13), 3.0, fast=False, **KW)
    np.testing.assert_array_equal(built["n.y"], rows[2])


def test_sensor_bad_parameters_are_refused():
    for kw, word in (({"latency": -1}, "latency"), ({"latency": 1.5}, "latency"),
                     ({"quantum": -0.1}, "quantum"), ({"power": -1.0}, "power"),
                     ({"seed": -3}, "seed"), ({"lower": 1.0, "upper": 0.0}, "lower"),
                     ({"Ts": 0.0}, "period")):
        with pytest.raises(DiagramError, match=word):
            Sensor(**{"Ts": 0.1, **kw})
