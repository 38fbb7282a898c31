"""The hybrid-time example diagrams (diagrams/examples/): each runs with ``blocksim run``, the
compiled path equals the plain path to 1e-12, a batch of 16 equals 16 single runs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim import cli
from blocksim.files import DiagramFile
from blocksim.run.batch import simulate_batch

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "diagrams" / "examples"
HYBRID = ["sampled_p", "two_rate", "bouncing_ball", "thermostat", "sampled_subsystem"]
RTOL = 1e-12


def test_the_hybrid_examples_are_there():
    assert {f.stem for f in EXAMPLES.glob("*.toml")} >= set(HYBRID)


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.stem)
def test_every_example_runs_with_blocksim_run(path, tmp_path, capsys):
    code = cli.main(["run", str(path), "--out", str(tmp_path / path.stem), "--no-fast"])
    out = capsys.readouterr()
    assert code == 0, (path.name, out.out, out.err)
    assert (tmp_path / path.stem / "signals.csv").is_file()


def test_bouncing_ball_run_writes_its_impacts_to_events_csv(tmp_path, capsys):
    code = cli.main(["run", str(EXAMPLES / "bouncing_ball.toml"), "--out", str(tmp_path),
                     "--no-fast"])
    capsys.readouterr()
    assert code == 0
    rows = (tmp_path / "events.csv").read_text().splitlines()
    assert rows[0] == "t,block,guard"
    first = rows[1].split(",")
    assert first[1:] == ["v", "reset"]
    assert abs(float(first[0]) - np.sqrt(2 * 10.0 / 9.81)) < 1e-9


def test_thermostat_switches_at_the_exponential_times():
    # T -> T_eq = T_out + rise * heater with time constant tau: heating from T0 = 15 to 21
    # towards 41, cooling from 21 to 19 towards 5, heating from 19 to 21, ...
    res = DiagramFile.read(EXAMPLES / "thermostat.toml").simulate(fast=False)
    tau = 3600.0
    heat_up, cool = tau * math.log((41 - 19) / (41 - 21)), tau * math.log((21 - 5) / (19 - 5))
    times = [tau * math.log((41 - 15) / (41 - 21))]
    while times[-1] <= 14400.0:
        times.append(times[-1] + (cool if len(times) % 2 else heat_up))
    times = np.array(times[:-1])
    assert len(times) > 20
    ev = [(float(t), g) for t, b, g in res.events if b == "relay"]
    assert [g for _, g in ev] == ["on", "off"] * (len(times) // 2) + ["on"] * (len(times) % 2)
    np.testing.assert_allclose([t for t, _ in ev], times, rtol=1e-9, atol=0)
    T = res["room.y"]
    after = T[res.t > times[0]]  # once warm, the room stays within the hysteresis band
    assert after.min() > 19.0 - 1e-6 and after.max() < 21.0 + 1e-6


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
def test_sampled_subsystem_is_the_discrete_pi_it_implements(fast):
    # At each hit t_k = k T: u_k = Kp e_k + Ki I_k (outputs first), I_k+1 = I_k + T e_k (one
    # RK4 step of I' = e with e held: exact), and the plant 1/(s + 1) under the held u_k:
    # y_k+1 = a y_k + (1 - a) u_k, a = exp(-T).
    res = DiagramFile.read(EXAMPLES / "sampled_subsystem.toml").simulate(fast=fast)
    T, Kp, Ki = 0.01, 2.0, 1.0
    a = math.exp(-T)
    n = 1000
    y, u, integral = np.zeros(n + 1), np.zeros(n + 1), 0.0
    for k in range(n + 1):
        e = (1.0 if k >= 50 else 0.0) - y[k]  # the reference steps at 0.5 s = hit 50
        u[k] = Kp * e + Ki * integral
        integral += T * e
        if k < n:
            y[k + 1] = a * y[k] + (1 - a) * u[k]
    np.testing.assert_allclose(res.t, T * np.arange(n + 1), rtol=0, atol=1e-12)
    assert np.max(np.abs(res["plant.y"] - y)) < 1e-9
    assert np.max(np.abs(res["ctrl.u"] - u)) < 1e-9


def assert_same(fast: bs.SimulationResult, plain: bs.SimulationResult) -> None:
    np.testing.assert_array_equal(fast.t, plain.t)
    for name in plain.signals:
        a, b = fast[name], plain[name]
        s = max(float(np.max(np.abs(b))), 1.0)
        np.testing.assert_allclose(a / s, b / s, rtol=0, atol=RTOL, err_msg=name)


@pytest.mark.parametrize("name", HYBRID)
def test_compiled_equals_plain_on_each_example(name):
    pytest.importorskip("numba")
    spec = DiagramFile.read(EXAMPLES / f"{name}.toml")
    fast = spec.simulate(fast=True)
    plain = spec.simulate(fast=False)
    assert fast.meta["fast_path"]["used"] and not plain.meta["fast_path"]["used"]
    assert_same(fast, plain)


@pytest.mark.parametrize("fast", [False, True], ids=["plain", "compiled"])
@pytest.mark.parametrize("name, param, values", [
    ("sampled_p", "gain.k", np.linspace(0.5, 4.0, 16)),
    ("two_rate", "pi.kp", np.linspace(0.5, 4.0, 16)),
])
def test_a_batch_of_16_equals_16_single_runs(name, param, values, fast):
    model = DiagramFile.read(EXAMPLES / f"{name}.toml").build()
    kw = {"solver": "rk4", "dt": 1e-3, "log_dt": 0.01}
    br = simulate_batch(model, 1.0, params={param: values}, fast=fast, **kw)
    for j, v in enumerate(values):
        single = bs.simulate(model, 1.0, params={param: v}, fast=fast, **kw)
        for sig in single.signals:
            np.testing.assert_allclose(br[j][sig], single[sig], rtol=0, atol=RTOL,
                                       err_msg=f"{sig}, variant {j}")
