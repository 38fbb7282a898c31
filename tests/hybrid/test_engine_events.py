"""Zero-crossing events in the engine: location, resets, terminal guards, chattering, logging.

The ball is written here (one block: h' = v, v' = -g, guard h falling, reset v -> -e v), so
these tests depend on the engine only.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError, SimulationError
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.run.batch import simulate_batch
from blocksim.run.events import write_events_csv
from blocksim.run.results import SimulationResult

H0, G, E = 10.0, 9.81, 0.8


class Ball(Block):
    """A ball bouncing on the floor h = 0."""

    n_guards = 1
    guard_directions = (-1,)
    guard_names = ("impact",)

    def __init__(self, h0: float = H0, g: float = G, e: float = E, stop: bool = False):
        super().__init__(outputs={"h": Port(reads=()), "v": Port(reads=())}, n_states=2,
                         x0=[h0, 0.0], params={"g": g, "e": e}, state_names=["h", "v"])
        self.terminal = (stop,)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0], x[1])

    @staticmethod
    def derivatives(t, x, u, p):
        return (x[1], -p[0])

    @staticmethod
    def guards(t, x, u, p):
        return (x[0],)

    def reset(self, t, x, u, p, k):
        return np.array([x[0], -p[1] * x[1]])


def ball(**kw) -> bs.Diagram:
    d = bs.Diagram("ball")
    d.add("ball", Ball(**kw))
    return d


def impacts(n: int, e: float = E) -> tuple[np.ndarray, np.ndarray]:
    """The first ``n`` impact times and the rebound speeds after them (closed form)."""
    v = math.sqrt(2 * G * H0)
    t = [math.sqrt(2 * H0 / G)]
    speeds = []
    for _ in range(n):
        v *= e
        speeds.append(v)
        t.append(t[-1] + 2 * v / G)
    return np.array(t[:n]), np.array(speeds)


PATHS = {
    "RK45-plain": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, False),
    "RK45-compiled": ({"solver": "RK45", "rtol": 1e-12, "atol": 1e-12}, True),
    "rk4-plain": ({"solver": "rk4", "dt": 2e-3}, False),
    "rk4-compiled": ({"solver": "rk4", "dt": 2e-3}, True),
}


def rebound_speeds(res: SimulationResult, t_ev: np.ndarray) -> np.ndarray:
    """v just after each impact, from the first sample after it (v is linear in flight)."""
    out = []
    for tk in t_ev:
        i = int(np.searchsorted(res.t, tk, side="right"))
        out.append(float(res["ball.v"][i]) + G * (res.t[i] - tk))
    return np.array(out)


@pytest.mark.parametrize("path", list(PATHS))
def test_bouncing_ball_impacts_equal_the_closed_form(path):
    kw, fast = PATHS[path]
    res = bs.simulate(ball(), 11.5, log_dt=0.01, fast=fast, **kw)
    assert res.meta["fast_path"]["used"] is fast
    t_ev = np.array([t for t, _, _ in res.events])
    assert {(b, g) for _, b, g in res.events} == {("ball", "impact")}
    assert len(t_ev) == 10 and res.meta["events"] == 10
    want_t, want_v = impacts(10)
    assert abs(t_ev[0] - math.sqrt(2 * H0 / G)) < 1e-9
    np.testing.assert_allclose(t_ev, want_t, rtol=0, atol=1e-8)
    np.testing.assert_allclose(rebound_speeds(res, t_ev), want_v, rtol=0, atol=1e-8)
    assert res["ball.h"].min() > -1e-8  # never through the floor


@pytest.mark.parametrize("solver", ["RK45", "rk4"])
def test_compiled_equals_plain_with_events(solver):
    kw = {"dt": 1e-3} if solver == "rk4" else {"rtol": 1e-10, "atol": 1e-12}
    a = bs.simulate(ball(), 6.0, solver=solver, log_dt=0.01, fast=False, **kw)
    b = bs.simulate(ball(), 6.0, solver=solver, log_dt=0.01, fast=True, **kw)
    np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose([t for t, _, _ in a.events], [t for t, _, _ in b.events],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("fast", [False, True])
def test_a_zeno_ball_ends_with_the_chattering_error(fast):
    with pytest.raises(SimulationError, match="block 'ball' is chattering") as info:
        bs.simulate(ball(e=0.5), 10.0, solver="RK45", rtol=1e-10, atol=1e-12, log_dt=0.01,
                    fast=fast)
    err = info.value
    assert err.block == "ball" and err.port == "impact"
    # the rebounds accumulate at t1 (1 + 2 e / (1 - e)), here 3 t1
    assert err.time == pytest.approx(3 * math.sqrt(2 * H0 / G), abs=1e-6)
    assert err.result is not None and err.result.t[-1] > 4.2
    assert len(err.result.events) > 100


def test_a_terminal_guard_ends_the_run_at_the_event_with_status_ok():
    res = bs.simulate(ball(stop=True), 5.0, solver="RK45", rtol=1e-12, atol=1e-12,
                      log_dt=0.01, fast=False)
    t1 = math.sqrt(2 * H0 / G)
    assert res.meta["status"] == "ok"
    assert res.events == [(pytest.approx(t1, abs=1e-9), "ball", "impact")]
    assert res.t[-1] == pytest.approx(t1, abs=1e-9)


def test_events_are_saved_with_the_result_and_written_as_csv(tmp_path):
    res = bs.simulate(ball(), 4.0, solver="RK45", log_dt=0.05, fast=False)
    back = SimulationResult.load(res.save(tmp_path / "r.npz"))
    assert back.events == res.events and len(res.events) == 2
    write_events_csv(tmp_path / "events.csv", res.events)
    with open(tmp_path / "events.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "block", "guard"]
    assert [(float(t), b, g) for t, b, g in rows[1:]] == res.events


def test_a_batch_with_guards_runs_its_variants_one_by_one():
    es = np.linspace(0.5, 0.9, 16)
    b = simulate_batch(ball(), 3.0, params={"ball.e": es}, solver="RK45", rtol=1e-10,
                       atol=1e-12, log_dt=0.05, fast=False, min_batch=1)
    assert "one by one" in b.meta["path"] and "guards" in b.meta["one_by_one"]
    for j in (0, 9, 15):
        one = bs.simulate(ball(), 3.0, params={"ball.e": es[j]}, solver="RK45", rtol=1e-10,
                          atol=1e-12, log_dt=0.05, fast=False)
        np.testing.assert_array_equal(b[j].X, one.X)
        assert b[j].events == one.events


def test_inconsistent_guard_declarations_are_refused_naming_the_block():
    class Bad(Block):
        n_guards = 2
        guard_directions = (1,)

        def __init__(self):
            super().__init__(outputs={"y": Port(reads=())})

        @staticmethod
        def guards(t, x, u, p):
            return (1.0, 1.0)

    d = bs.Diagram("bad")
    d.add("odd", Bad())
    with pytest.raises(DiagramError, match="'odd'.*guard_directions has 1 entries for 2"):
        d.build()
