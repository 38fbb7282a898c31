"""Nonlinearities: the harness, their values, and the rate limiter's slope and ramp."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.library import (
    Abs,
    DeadZone,
    MinMax,
    PiecewiseLinear,
    Quantizer,
    RateLimiter,
    Sign,
)
from blocksim.testing import check_block, evaluate_block

AWAY_FROM_TIES = {"u1": 0.3, "u2": -0.4, "u3": 1.1}


@pytest.mark.parametrize("make, kw", [
    (lambda: DeadZone(), {"u_scale": 2.0}),
    (lambda: DeadZone([-1.0, -0.2], [0.3, 1.0]), {"u_scale": 2.0}),
    (lambda: Quantizer(0.25), {"u_scale": 2.0}),
    (lambda: Quantizer(0.5, shape=3), {"u_scale": 2.0}),
    (lambda: MinMax(), {"u_nominal": {"u1": 0.3, "u2": -0.4}}),
    (lambda: MinMax("max", 3, shape=2), {"u_nominal": AWAY_FROM_TIES}),
    (lambda: Abs(), {"u_nominal": {"u": 0.5}}),
    (lambda: Abs(shape=2), {"u_nominal": {"u": [0.5, -0.7]}}),
    (lambda: Sign(), {"u_nominal": {"u": 0.5}}),
    (lambda: RateLimiter(2.0, 1.0, tau=0.1), {}),
    (lambda: RateLimiter(1.0, y0=[0.0, 1.0]), {}),
], ids=["deadzone", "deadzone-vector", "quantizer", "quantizer-vector", "min", "max-3",
        "abs", "abs-vector", "sign", "ratelimiter", "ratelimiter-vector"])
def test_nonlinearities_pass_the_harness(make, kw):
    assert check_block(make(), **kw).jacobian_checked


def y_of(block, **u):
    return evaluate_block(block, u=u)[0]["y"]


def test_static_values():
    assert y_of(DeadZone(-0.5, 1.0), u=2.0) == pytest.approx(1.0)
    assert y_of(DeadZone(-0.5, 1.0), u=-2.0) == pytest.approx(-1.5)
    assert y_of(DeadZone(-0.5, 1.0), u=0.7) == 0.0
    assert y_of(Quantizer(0.25), u=0.374) == pytest.approx(0.25)
    assert y_of(Quantizer(0.25), u=0.375) == pytest.approx(0.5)  # halves up
    assert y_of(Quantizer(0.25), u=-0.376) == pytest.approx(-0.5)
    assert y_of(MinMax("max", 3), u1=1.0, u2=3.0, u3=-2.0) == 3.0
    assert y_of(MinMax("min", 3), u1=1.0, u2=3.0, u3=-2.0) == -2.0
    np.testing.assert_array_equal(y_of(MinMax("min", 2, shape=2), u1=[1.0, -1.0],
                                       u2=[0.0, 4.0]), [0.0, -1.0])
    np.testing.assert_array_equal(y_of(Abs(shape=3), u=[-2.0, 0.0, 3.0]), [2.0, 0.0, 3.0])
    np.testing.assert_array_equal(y_of(Sign(shape=3), u=[-2.0, 0.0, 3.0]), [-1.0, 0.0, 1.0])
    assert np.isnan(y_of(Sign(), u=np.nan))


@pytest.mark.parametrize("make", [lambda: DeadZone(1.0, -1.0), lambda: Quantizer(0.0),
                                  lambda: MinMax("mean"), lambda: RateLimiter(-1.0)])
def test_bad_parameters_are_refused(make):
    with pytest.raises(DiagramError):
        make()


def test_rate_limiter_slope_never_exceeds_its_limits_and_follows_the_analytic_ramp():
    rising, falling, tau = 2.0, 1.0, 0.01
    d = bs.Diagram("ramp")
    d.add("u", PiecewiseLinear([0.0, 0.5, 2.0], [0.0, 1.0, -1.0], hold=True))
    d.add("rl", RateLimiter(rising, falling, tau=tau))
    d.connect("u.y -> rl.u")
    dt = 1e-3
    res = bs.simulate(d, 5.0, solver="rk4", dt=dt, log_dt=dt)
    t, y = res.t, res["rl.y"]
    slope = np.diff(y) / np.diff(t)
    assert slope.max() <= rising * (1 + 1e-9)
    assert slope.min() >= -falling * (1 + 1e-9)
    # the rise: exactly the ramp of the limit until |u - y| < rising * tau
    up = (t >= 0.5) & (t <= 0.5 + (1.0 - rising * tau) / rising - dt)
    np.testing.assert_allclose(y[up], rising * (t[up] - 0.5), rtol=0, atol=1e-9)
    assert y[t < 0.5].max() == 0.0
    # the fall from (nearly) 1 at t = 2, at the falling rate
    y2 = y[np.searchsorted(t, 2.0)]
    down = (t >= 2.0) & (t <= 2.0 + (y2 + 1.0 - falling * tau) / falling - dt)
    np.testing.assert_allclose(y[down], y2 - falling * (t[down] - 2.0), rtol=0, atol=1e-9)
    assert y[-1] == pytest.approx(-1.0, abs=1e-9)  # settled on the input
