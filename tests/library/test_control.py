"""PID and Actuator: the harness, python-control's closed forms, anti-windup and limits."""

from __future__ import annotations

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.library import LTI, PID, Actuator, Constant, Step
from blocksim.testing import check_block

GAINS = {"kp": 2.0, "ki": 1.5, "kd": 0.4, "n": 20.0, "b": 0.6, "c": 0.3}
TIGHT = {"solver": "RK45", "rtol": 1e-12, "atol": 1e-14}


@pytest.mark.parametrize("make", [
    lambda: PID(**GAINS),
    lambda: PID(**GAINS, lower=-0.5, upper=0.5, anti_windup="clamping"),
    lambda: PID(**GAINS, lower=-0.5, upper=0.5, anti_windup="back-calculation", kb=3.0),
    lambda: Actuator(),
    lambda: Actuator(10.0, 0.5, -1.0, 1.0, 2.0),
], ids=["pid", "pid-clamping", "pid-back-calculation", "actuator", "actuator-limited"])
def test_control_blocks_pass_the_harness(make):
    assert check_block(make(), u_scale=0.3, x_scale=0.1).jacobian_checked


def pid_loop(pid: PID, r: float = 1.0, t_step: float = 0.0) -> bs.Diagram:
    """``pid`` on the plant 1/(s + 1), setpoint ``r`` from ``t_step``."""
    d = bs.Diagram("pid_loop")
    d.add("r", Step(t_step, 0.0, r) if t_step > 0 else Constant(r))
    d.add("pid", pid)
    d.add("plant", LTI(num=[1.0], den=[1.0, 1.0]))
    d.connect("r.y -> pid.r")
    d.connect("plant.y -> pid.y")
    d.connect("pid.u -> plant.u")
    return d


def test_pid_on_first_order_plant_matches_python_control_closed_form():
    s = control.tf("s")
    g = GAINS
    plant = 1 / (s + 1)
    c_r = g["kp"] * g["b"] + g["ki"] / s + g["kd"] * g["c"] * s / (1 + s / g["n"])
    c_y = g["kp"] + g["ki"] / s + g["kd"] * s / (1 + s / g["n"])
    closed = control.minreal(control.feedback(plant, c_y) * c_r, verbose=False)
    t = np.linspace(0.0, 8.0, 801)
    ref = control.forced_response(control.ss(closed), T=t, U=np.ones_like(t)).outputs
    res = bs.simulate(pid_loop(PID(**GAINS)), 8.0, log_dt=0.01, **TIGHT)
    np.testing.assert_array_equal(res.t, t)
    np.testing.assert_allclose(res["plant.y"], ref, rtol=0, atol=1e-9)
    # the control signal too: u = C_r r - C_y y
    u_ref = control.forced_response(control.ss(control.minreal(
        c_r * control.feedback(1, plant * c_y), verbose=False)), T=t, U=np.ones_like(t)).outputs
    np.testing.assert_allclose(res["pid.u"], u_ref, rtol=0, atol=1e-9)


def windup_run(mode: str) -> bs.SimulationResult:
    pid = PID(kp=1.0, ki=2.0, lower=-1.0, upper=1.0, anti_windup=mode, kb=4.0)
    d = bs.Diagram("windup")
    d.add("r", Step(6.0, 3.0, 0.0))  # an unreachable setpoint, then back to 0
    d.add("pid", pid)
    d.add("plant", LTI(num=[1.0], den=[1.0, 1.0]))
    d.connect("r.y -> pid.r")
    d.connect("plant.y -> pid.y")
    d.connect("pid.u -> plant.u")
    return bs.simulate(d, 12.0, log_dt=0.01, solver="RK45", rtol=1e-8, atol=1e-10)


def test_anti_windup_by_clamping_and_back_calculation():
    runs = {m: windup_run(m) for m in ("none", "clamping", "back-calculation")}
    for res in runs.values():
        assert np.all(np.abs(res["pid.u"]) <= 1.0)
    i_end = {m: r.state("pid")[r.t.searchsorted(6.0) - 1, 0] for m, r in runs.items()}
    # no anti-windup: the integral of ki * (3 - y) keeps growing (y <= 1)
    assert i_end["none"] > 2.0 * 2.0 * 5.0
    # clamping: the integral stops once the output saturates (v = 1 + ...: a small i)
    assert i_end["clamping"] < 1.0
    # back-calculation: i tracks the point where ki e + kb (u - v) = 0, with u = 1
    bc = runs["back-calculation"]
    k = bc.t.searchsorted(6.0) - 1
    e = 3.0 - bc["plant.y"][k]
    v = 1.0 + 2.0 * e / 4.0
    assert i_end["back-calculation"] == pytest.approx(v - 1.0 * e, abs=1e-3)
    # after the setpoint returns to 0, the wound-up loop stays saturated far longer
    def saturated_for(res):
        after = (res.t > 6.0) & (res["pid.u"] >= 1.0 - 1e-12)
        return after.sum() * 0.01
    assert saturated_for(runs["none"]) > 3.0
    assert saturated_for(runs["clamping"]) < 0.05
    assert saturated_for(runs["back-calculation"]) < 0.05


def actuator_loop(act: Actuator, u: float) -> bs.Diagram:
    d = bs.Diagram("act")
    d.add("u", Step(0.1, 0.0, u))
    d.add("act", act)
    d.connect("u.y -> act.u")
    return d


def test_actuator_unlimited_is_the_second_order_system():
    w, z = 12.0, 0.45
    t = np.linspace(0.0, 2.0, 201)
    res = bs.simulate(actuator_loop(Actuator(w, z), 0.8), 2.0, log_dt=0.01, **TIGHT)
    sys = control.tf([w * w], [1.0, 2 * z * w, w * w])
    tau = np.clip(t - 0.1, 0.0, None)
    ref = 0.8 * control.step_response(sys, T=tau[t >= 0.1]).outputs
    np.testing.assert_allclose(res["act.y"][t >= 0.1], ref, rtol=0, atol=1e-9)
    assert np.all(res["act.y"][t < 0.1] == 0.0)


def test_actuator_rate_and_position_limits():
    res = bs.simulate(actuator_loop(Actuator(30.0, 0.9, -0.5, 0.5, 2.0, unit="rad"), 3.0),
                      2.0, log_dt=1e-3, **TIGHT)
    assert np.max(np.abs(res["act.rate"])) <= 2.0 * (1 + 1e-9)
    assert np.max(res["act.rate"]) == pytest.approx(2.0, rel=1e-3)  # the limit is reached
    assert res["act.y"][-1] == pytest.approx(0.5, abs=1e-6)  # the command is limited
    assert res.unit("act.rate") == "rad/s"


@pytest.mark.parametrize("make", [lambda: PID(n=0.0), lambda: PID(lower=1.0, upper=0.0),
                                  lambda: PID(anti_windup="reset"), lambda: Actuator(zeta=0.0),
                                  lambda: Actuator(rate_limit=0.0)])
def test_bad_parameters_are_refused(make):
    with pytest.raises(DiagramError):
        make()
