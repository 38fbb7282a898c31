"""The Figure 1 loop at its actuators, short forms of ``bench/ahv_margins.py``: the margins at
t = 2 s of the main job's trajectory (the table of docs/paper-scenario.md), and the simulated
check of the delta_e loop at trim at one frequency."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import blocksim as bs
from bench.ahv_margins import (
    ACTUATORS,
    TOML,
    injection_model,
    measured_loop,
    per_block,
)
from blocksim.analysis.loops import loop_transfer
from blocksim.analysis.margins import loop_margins
from blocksim.files import load_file


@pytest.fixture(scope="module")
def spec():
    return load_file(TOML)


def test_margins_at_t2_are_those_of_the_docs(spec):
    model = spec.build(None, {})
    kw = spec.solver_settings(None, {}).simulate_kwargs()
    kw.update(log_dt=1.0, log=["sat.y"])
    x2 = bs.simulate(model, 2.0, **kw).X[-1]
    w = np.logspace(-3, 2, 600)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        de = loop_margins(loop_transfer(model, ACTUATORS["delta_e"], x2, t=2.0), "de", w)
        bc = loop_margins(loop_transfer(model, ACTUATORS["beta_c"], x2, t=2.0), "bc", w)
    # docs/paper-scenario.md, 'Stability margins at the actuators', rows t = 2 s (3 digits)
    assert f"{de.phase_margin:.3g} at {de.w_gain:.3g}" == "48 at 3.78"
    assert f"{de.gain_margin_db:.3g} at {de.w_phase:.3g}" == "-3.04 at 2"
    assert f"{bc.phase_margin:.3g} at {bc.w_gain:.3g}" == "19.6 at 0.565"
    assert f"{bc.disk_margin:.3g}" == "0.207" and f"{de.disk_margin:.3g}" == "0.341"


def test_delta_e_loop_simulated_at_trim_matches_the_linear_loop(spec):
    trim = {"V_final": spec.parameter_values()["V0"], "h_final": spec.parameter_values()["h0"]}
    model = injection_model(spec, trim)
    x = model.initial_state()
    L = loop_transfer(model, ACTUATORS["delta_e"], x, t=0.0)
    w = 7.5  # about twice the crossover
    sim = measured_loop(spec, trim, 0.0, per_block(model, x), w, 1e-4, periods=2, settle=4,
                        model=model, samples=32)
    lin = complex(np.asarray(L(1j * w)).reshape(-1)[0])
    assert abs(abs(sim) / abs(lin) - 1.0) < 0.02
    assert abs(math.degrees(np.angle(sim / lin))) < 2.0
