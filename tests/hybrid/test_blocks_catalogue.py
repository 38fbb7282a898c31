"""Every hybrid-time block passes check_block, is exported under the names the issue lists
and can be built from a diagram file."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import blocksim.library as lib
from blocksim.files import registry
from blocksim.library import (
    BandLimitedWhiteNoise,
    DiscreteIntegrator,
    DiscretePID,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    Integrator,
    RateTransition,
    Relay,
    Switch,
    UnitDelay,
    ZeroOrderHold,
)
from blocksim.testing import check_block

BLOCKS = {
    "ZeroOrderHold": lambda: ZeroOrderHold(0.1, shape=3),
    "UnitDelay": lambda: UnitDelay(0.1, x0=[1.0, 2.0]),
    "DiscreteStateSpace": lambda: DiscreteStateSpace([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.0]],
                                                     [[1.0, 0.0], [0.0, 2.0]],
                                                     [[0.2], [0.0]], Ts=0.1),
    "DiscreteTransferFunction": lambda: DiscreteTransferFunction([1.0, 0.5], [1.0, -0.5], 0.1),
    "DiscreteIntegrator-forward": lambda: DiscreteIntegrator(0.1, gain=2.0),
    "DiscreteIntegrator-backward": lambda: DiscreteIntegrator(0.1, method="backward",
                                                              lower=-1.0, upper=1.0),
    "DiscretePID-clamping": lambda: DiscretePID(0.01, kp=2.0, ki=1.0, kd=0.1, lower=-1.0,
                                                upper=1.0),
    "DiscretePID-back_calculation": lambda: DiscretePID(0.01, kp=2.0, ki=1.0,
                                                        anti_windup="back_calculation",
                                                        lower=-1.0, upper=1.0),
    "DiscretePID-integral-only": lambda: DiscretePID(0.01, kp=0.0, ki=1.0),
    "RateTransition": lambda: RateTransition(0.01, 0.05),
    "LimitedIntegrator": lambda: Integrator(0.0, lower=-1.0, upper=1.0),
    "ResettableIntegrator": lambda: Integrator(0.0, reset="rising", reset_value_input=True),
    "LimitedResettableIntegrator": lambda: Integrator(0.5, lower=0.0, upper=1.0,
                                                      reset="either"),
    "Relay": lambda: Relay(),
    "Switch": lambda: Switch(0.5),
    "Switch-vector": lambda: Switch(shape=3),
    "BandLimitedWhiteNoise": lambda: BandLimitedWhiteNoise(0.1, 0.01, seed=3, shape=2),
}


@pytest.mark.parametrize("name", list(BLOCKS))
def test_check_block_passes(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no conservative feedthrough declaration either
        report = check_block(BLOCKS[name]())
    assert report.n_samples > 0


def test_names_are_exported_as_the_issue_lists():
    for name in ("ZeroOrderHold", "UnitDelay", "DiscreteStateSpace", "DiscreteTransferFunction",
                 "DiscreteIntegrator", "DiscretePID", "RateTransition", "Relay", "Switch",
                 "BandLimitedWhiteNoise", "LimitedIntegrator"):
        assert name in lib.__all__ and hasattr(lib, name)
        assert registry.get_block_type(name).origin == "blocksim"


def test_discrete_blocks_declare_their_rate_and_the_others_none():
    assert ZeroOrderHold(0.1, offset=0.02).sample_time.describe() == (
        "discrete (period 0.1 s, offset 0.02 s)")
    assert Relay().sample_time.kind == "continuous"
    assert Integrator(0.0, upper=1.0).sample_time.kind == "continuous"


def test_limited_integrator_guards_follow_its_mode():
    b = Integrator(0.0, lower=-1.0, upper=2.0, reset="rising", reset_value_input=True)
    assert b.guard_names == ("reset", "upper", "lower", "release")
    assert b.guard_directions == (1, 1, -1, -1)
    p = b.param_vector()
    g = np.zeros(4)
    b.guards_into(0.0, np.array([0.5, 0.0]), np.array([3.0, -0.2, 7.0]), p, g)
    np.testing.assert_array_equal(g, [-0.2, -1.5, 1.5, 1.0])  # free: no release to watch
    b.guards_into(0.0, np.array([2.0, 1.0]), np.array([3.0, -0.2, 7.0]), p, g)
    np.testing.assert_array_equal(g, [-0.2, 0.0, 3.0, 3.0])  # at upper: the release is u
    # at a bound the state holds while the input pushes outward and leaves when it turns
    assert b.derivatives(0.0, np.array([2.0, 1.0]), np.array([3.0]), p) == (0.0, 0.0)
    assert b.derivatives(0.0, np.array([2.0, 1.0]), np.array([-3.0]), p) == (-3.0, 0.0)
    assert b.derivatives(0.0, np.array([-1.0, -1.0]), np.array([-3.0]), p) == (0.0, 0.0)
    assert b.derivatives(0.0, np.array([0.5, 1.0]), np.array([3.0]), p) == (3.0, 0.0)
    # an x0 at a bound starts in that bound's mode
    assert Integrator(1.0, upper=1.0).x0.tolist() == [1.0, 1.0]
    assert Integrator(-1.0, lower=-1.0).x0.tolist() == [-1.0, -1.0]
    # the resets: to a bound and held, freed, and to the reset value (clipped to the bounds)
    x, u = np.array([2.0, 0.0]), np.array([3.0, 0.0, 7.0])
    np.testing.assert_array_equal(b.reset(0.0, x, u, p, 1), [2.0, 1.0])
    np.testing.assert_array_equal(b.reset(0.0, x, u, p, 2), [-1.0, -1.0])
    np.testing.assert_array_equal(b.reset(0.0, np.array([2.0, 1.0]), u, p, 3), [2.0, 0.0])
    np.testing.assert_array_equal(b.reset(0.0, x, u, p, 0), [2.0, 1.0])  # 7 clipped, held
    np.testing.assert_array_equal(b.reset(0.0, x, np.array([-3.0, 0.0, 0.5]), p, 0),
                                  [0.5, 0.0])


def test_relay_and_switch_resets():
    r = Relay(on_point=1.0, off_point=-1.0, on_value=5.0, off_value=-5.0)
    p = r.param_vector()
    assert r.guards(0.0, [0.0], [0.5], p) == (-0.5, 1.5)
    assert r.outputs(0.0, r.reset(0.0, [0.0], [1.0], p, 0), [1.0], p) == (5.0,)
    assert r.outputs(0.0, r.reset(0.0, [1.0], [-1.0], p, 1), [-1.0], p) == (-5.0,)
    s = Switch(threshold=0.2, shape=2)
    y = np.zeros(2)
    s.outputs_into(0.0, np.array([0.0]), np.array([1.0, 2.0, 0.9, 3.0, 4.0]),
                   s.param_vector(), y)
    np.testing.assert_array_equal(y, [3.0, 4.0])  # mode 0: u3, whatever u2 says
    assert s.guards(0.0, [0.0], np.array([1.0, 2.0, 0.9, 3.0, 4.0]), s.param_vector()) == (
        pytest.approx(0.7), pytest.approx(0.7))
