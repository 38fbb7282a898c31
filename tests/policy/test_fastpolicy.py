"""The ``fast="auto"`` policy on a cache miss (blocksim.run.fastpolicy): a short run runs plain
and says so, a long one restarts compiled, ``fast=True``/``False`` are never probed.

No test compiles anything: the clock is a fake one (each reading advances it by a fixed
step), the cache check is replaced where a miss is needed, and the compiled path's choice
(``choose_path``) is a recorder that returns the plain path, so that what the policy asked
for is visible and the runs stay fast.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import FastPathWarning
from blocksim.library import Function, Gain, Integrator, Step
from blocksim.run import fastpolicy
from blocksim.run import simulate as simulate_module
from blocksim.run.fastpolicy import Probe, decide, plain_probe, planned_runs
from blocksim.run.paths import fast_default
from blocksim.run.settings import RunSettings

FIXED = {"solver": "rk4", "dt": 1e-3}


class FakeClock:
    """A clock that advances by ``step`` seconds at each reading."""

    def __init__(self, step: float = 1e-3) -> None:
        self.now = 0.0
        self.step = step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


def decay() -> bs.CompiledModel:
    d = bs.Diagram("policy_decay")
    d.add("x", Integrator(x0=1.0))
    d.add("k", Gain(-1.0))
    d.connect_all(["x.y -> k.u", "k.y -> x.u"])
    return d.build()


def oscillator() -> bs.CompiledModel:
    d = bs.Diagram("policy_oscillator")
    d.add("p", Integrator(x0=1.0))
    d.add("v", Integrator(x0=0.0))
    d.add("k", Gain(-4.0))
    d.connect_all(["v.y -> p.u", "p.y -> k.u", "k.y -> v.u"])
    return d.build()


def fake_clock(monkeypatch, step: float) -> None:
    """Runs probed with a :class:`FakeClock` of ``step`` seconds per reading."""
    monkeypatch.setattr(simulate_module, "plain_probe",
                        functools.partial(plain_probe, clock=FakeClock(step)))


@pytest.fixture
def miss(monkeypatch):
    """A cache miss with a fake clock (2 ms per reading, about one per evaluation) and a
    compile estimate of 10 s (the calibrated constants may move); returns the list of
    ``(fast, solver)`` the compiled path was asked for."""
    monkeypatch.setattr(fastpolicy, "module_cached", lambda model, settings: False)
    monkeypatch.setattr(fastpolicy, "estimate_compile_s", lambda plan, solver: 10.0)
    fake_clock(monkeypatch, 2e-3)
    asked: list[tuple[object, str]] = []

    def recorder(model, fast, solver):
        asked.append((fast, solver))
        return None, {"used": False, "reason": "recorded by the test"}

    monkeypatch.setattr(simulate_module, "choose_path", recorder)
    return asked


# -- the decision table ----------------------------------------------------------------------
@pytest.mark.parametrize("elapsed, done, compile_s, runs, spent, plain", [
    (1.5, 0.5, 10.0, 1, 0.0, True),     # 1.5 s left plain against 10.3 s compiled
    (1.5, 0.01, 10.0, 1, 0.0, False),   # 148.5 s left against 25 s
    (1.5, 0.0, 10.0, 1, 0.0, False),    # nothing done: unbounded
    (2.0, 0.1, 10.0, 1, 0.0, False),    # 18 s left against 10 + 2 s
    (2.0, 0.2, 10.0, 1, 0.0, True),     # 8 s left against 10 + 1 s
    (1.0, 0.5, 0.8, 1, 0.0, True),      # a tie (1 s each way): plain
    (1.5, 0.2, 10.0, 1, 0.0, True),     # one run: 6 s left against 10.75 s
    (1.5, 0.2, 10.0, 3, 0.0, False),    # two more planned: 6 + 15 s against 12.25 s
    (1.5, 0.2, 10.0, 1, 8.0, False),    # 8 s spent plain before: 14 s against 10.75 s
], ids=["half-done", "far-from-done", "nothing-done", "compile-wins", "plain-wins", "tie",
        "one-run", "three-runs", "spent-before"])
def test_decision_table(elapsed, done, compile_s, runs, spent, plain):
    v = decide(elapsed, done, compile_s, runs, spent)
    assert v.plain is plain
    assert v.reason.endswith("went on plain" if plain else ": compiled")
    assert "compiled module not cached" in v.reason and "% of the horizon" in v.reason
    total = elapsed / done if done else math.inf
    assert v.compiled_s == pytest.approx(compile_s + runs * total / fastpolicy.COMPILED_SPEEDUP)


def test_the_probe_decides_at_the_budget_then_at_each_doubling():
    clock = FakeClock(0.0)
    probe = Probe(0.0, 10.0, compile_s=100.0, budget=1.5, clock=clock)
    probe.check(0.0)                      # the first evaluation starts the clock
    assert probe.next_check == pytest.approx(1.5)
    clock.now = 1.5
    probe.check(1.0)                      # 10 % in 1.5 s: 13.5 s left, against 101.5 s
    assert probe.verdict.plain and probe.next_check == pytest.approx(3.0)
    assert probe.meta["done"] == pytest.approx(0.1)
    probe.compile_s = 1.0
    clock.now = 3.0
    with pytest.raises(fastpolicy.ProbeStop, match="compiled"):
        probe.check(2.0)                  # 20 % in 3 s: 12 s left, against 2.5 s


# -- runs -----------------------------------------------------------------------------------
def test_a_short_run_on_a_cache_miss_runs_plain_and_says_so(miss):
    model = decay()
    r = bs.simulate(model, 0.1, fast="auto", **FIXED)
    fp = r.meta["fast_path"]
    assert miss == []                     # no compile asked for
    assert fp["used"] is False and fp["path"] == "plain" and fp["cache"] == "miss"
    assert fp["reason"].startswith("short run, compiled module not cached; the probe "
                                   "finished in ")
    assert fp["probe_elapsed_s"] < fastpolicy.PROBE_S
    json.dumps(r.meta)                    # the summary can hold it
    plain = bs.simulate(model, 0.1, fast=False, **FIXED)
    np.testing.assert_array_equal(r.t, plain.t)
    np.testing.assert_array_equal(r.X, plain.X)   # the probe changes no number


def test_a_run_that_goes_on_plain_after_a_decision(miss):
    r = bs.simulate(decay(), 1.0, fast="auto", **FIXED)   # 4000 evaluations: about 8 s
    fp = r.meta["fast_path"]
    assert miss == [] and fp["path"] == "plain"
    assert fp["reason"].endswith("went on plain") and fp["probe_elapsed_s"] >= 1.5


@pytest.mark.parametrize("model, t_end, step, kw", [
    (decay, 3.0, 2e-3, FIXED),                     # 12,000 evaluations: about 24 s
    (oscillator, 10.0, 2e-2, {"solver": "RK45", "rtol": 1e-8, "atol": 1e-10}),  # 1,604: 32 s
], ids=["rk4", "RK45"])
def test_a_long_run_on_a_cache_miss_restarts_compiled(miss, monkeypatch, model, t_end, step,
                                                      kw):
    fake_clock(monkeypatch, step)
    m = model()
    r = bs.simulate(m, t_end, fast="auto", log_dt=t_end / 100, **kw)
    assert miss == [("auto", kw["solver"])]   # the probe stopped the plain run: compile
    fp = r.meta["fast_path"]
    assert fp["policy"].endswith(": compiled") and fp["probe_elapsed_s"] >= 1.5
    assert fp["reason"] == "recorded by the test"
    # The probe's partial result is dropped: the result is the restarted run's, in full.
    again = bs.simulate(m, t_end, fast=False, log_dt=t_end / 100, **kw)
    assert r.t[-1] == t_end
    np.testing.assert_array_equal(r.t, again.t)
    np.testing.assert_array_equal(r.X, again.X)
    assert r.meta["n_rhs"] == again.meta["n_rhs"]


def test_fast_true_compiles_regardless_and_false_never(miss):
    model = decay()
    bs.simulate(model, 0.1, fast=True, **FIXED)
    bs.simulate(model, 0.1, fast=False, **FIXED)
    assert miss == [(True, "rk4"), (False, "rk4")]   # straight to choose_path, no probe


def test_only_auto_on_a_cache_miss_is_probed(monkeypatch):
    model = decay()
    settings = RunSettings("rk4", 0.0, 1.0, 1e-3).check()
    state = {"cached": False}
    monkeypatch.setattr(fastpolicy, "module_cached", lambda m, s: state["cached"])
    assert isinstance(plain_probe(model, "auto", settings), Probe)
    assert plain_probe(model, True, settings) is None
    assert plain_probe(model, False, settings) is None
    with fast_default("auto"):
        assert isinstance(plain_probe(model, None, settings), Probe)
    monkeypatch.setenv("BLOCKSIM_FAST", "1")
    assert plain_probe(model, None, settings) is None
    for state["cached"] in (True, None):      # cached, or cannot be told: as before
        assert plain_probe(model, "auto", settings) is None


def test_planned_runs_and_time_spent_count(miss):
    model = decay()
    settings = RunSettings("rk4", 0.0, 1.0, 1e-3).check()
    with pytest.raises(ValueError, match="at least 1"), planned_runs(0):
        pass
    with planned_runs(3):
        probe = plain_probe(model, "auto", settings)
        assert probe.runs == 3 and probe.verdict is None
        fastpolicy.record_run(model, probe, 2.0)
        assert plain_probe(model, "auto", settings).runs == 2
    assert fastpolicy.spent_plain_s(model) == 2.0
    # Plain runs of this model that took about a compile already: compile without a probe.
    fastpolicy.record_run(model, probe, probe.compile_s)
    r = bs.simulate(model, 0.1, fast="auto", **FIXED)
    assert miss == [("auto", "rk4")]
    assert "about a compile" in r.meta["fast_path"]["policy"]


# -- the cache check ------------------------------------------------------------------------
def test_module_cached_asks_the_backend_with_the_runs_solver(monkeypatch):
    pytest.importorskip("numba")
    import blocksim.backends.numba.plan as numba_plan

    model = decay()
    asked = []

    def backend(plan, name, solver=None):
        asked.append((plan, name, solver))
        return False

    monkeypatch.setattr(numba_plan, "module_cached", backend)
    assert fastpolicy.module_cached(model, RunSettings("RK45", 0.0, 1.0).check()) is False
    assert asked == [(model.plan, model.name, "RK45")]


def test_without_numba_the_cache_cannot_be_told(monkeypatch):
    import blocksim.backends.numba

    monkeypatch.setattr(blocksim.backends.numba, "numba_available", lambda: False)
    settings = RunSettings("rk4", 0.0, 1.0, 1e-3).check()
    assert fastpolicy.module_cached(decay(), settings) is None
    assert plain_probe(decay(), "auto", settings) is None


def test_a_model_that_cannot_compile_is_left_to_choose_path():
    d = bs.Diagram("policy_function")
    d.add("c", Step(t_step=0.2, final=1.0))
    d.add("f", Function(lambda t, x, u, p: (2.0 * u[0],), inputs={"u": ()},
                        outputs={"y": ()}))
    d.add("i", Integrator())
    d.connect_all(["c.y -> f.u", "f.y -> i.u"])
    model = d.build()
    settings = RunSettings("rk4", 0.0, 1.0, 1e-3).check()
    assert fastpolicy.module_cached(model, settings) is None
    assert plain_probe(model, "auto", settings) is None
    pytest.importorskip("numba")
    with pytest.warns(FastPathWarning, match="block 'f'"):
        r = bs.simulate(model, 0.5, fast="auto", **FIXED)
    assert "policy" not in r.meta["fast_path"]


def test_compile_estimate_grows_with_calls_and_code():
    small, big = decay(), oscillator()
    for m in (small, big):
        assert fastpolicy.kernel_code_size(m.plan) > 0
    est = fastpolicy.estimate_compile_s
    assert est(big.plan, "rk4") > est(small.plan, "rk4")
    assert est(small.plan, "RK45") - est(small.plan, "rk4") == pytest.approx(
        fastpolicy.COMPILE_LOOP_S["rk45"] - fastpolicy.COMPILE_LOOP_S["fixed"])
    assert fastpolicy.loop_kind(small.plan, "DOP853") == "scipy"


def test_a_radau_estimate_counts_the_radau_loop_until_it_is_cached(monkeypatch):
    small = decay()
    est = fastpolicy.estimate_compile_s
    assert fastpolicy.loop_kind(small.plan, "Radau") == "radau"
    monkeypatch.setattr(fastpolicy, "radau_loop_cached", lambda: True)
    warm = est(small.plan, "Radau")
    assert warm - est(small.plan, "RK45") == pytest.approx(
        fastpolicy.COMPILE_LOOP_S["radau"] - fastpolicy.COMPILE_LOOP_S["rk45"])
    monkeypatch.setattr(fastpolicy, "radau_loop_cached", lambda: False)
    assert est(small.plan, "Radau") - warm == pytest.approx(fastpolicy.RADAU_LOOP_COLD_S)


def test_the_cli_says_which_path_ran_and_why(tmp_path, capsys, monkeypatch):
    from blocksim import cli

    monkeypatch.setattr(fastpolicy, "module_cached", lambda model, settings: False)
    monkeypatch.setenv("BLOCKSIM_FAST", "auto")
    path = tmp_path / "decay.toml"
    path.write_text('wires = ["x.y -> k.u", "k.y -> x.u"]\n\n[diagram]\nname = "decay"\n\n'
                    '[blocks.x]\ntype = "Integrator"\nx0 = 1.0\n\n'
                    '[blocks.k]\ntype = "Gain"\nk = -1.0\n\n'
                    '[solver]\nmethod = "rk4"\ndt = 1e-3\nt_end = 0.05\n')
    code = cli.main(["run", str(path), "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert code == 0
    assert "plain path: " in out and "compiled module not cached" in out
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["run"]["fast_path"]["path"] == "plain"
