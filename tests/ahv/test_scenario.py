"""Scenario tests of the paper's loop (diagrams/fig1_ahv_dsc_ndo.toml), on a shortened horizon.

The full 300 s scenario (three Lambda values) is the main job (``blocksim run``) and is
benchmarked in bench/; here 0-160 s crosses the 150 s switch-on of the disturbances and the
parameter uncertainty, at the worst level of the paper (Lambda = 15 %).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import blocksim as bs
from ahv_blocks.disturbances import LEVELS
from ahv_blocks.metrics import scenario_metrics
from ahv_blocks.scenario import columns, run_scenario

T_SHORT = 160.0


def _run(spec, param_set=None, lam=15.0, t_end=T_SHORT):
    model = spec.build(param_set)
    settings = spec.solver_settings(param_set)
    res = bs.simulate(model, t_end, params={"unc.Lambda": lam}, **settings.simulate_kwargs())
    return res, scenario_metrics(columns(res))


@pytest.fixture(scope="module")
def with_ndo(fig1_file):
    return _run(fig1_file)


@pytest.fixture(scope="module")
def without_ndo(fig1_file):
    return _run(fig1_file, "no_ndo")


def test_figure1_file_builds_as_drawn(fig1_file):
    d, model = fig1_file.compile()
    types = [type(b).__name__ for b in model.blocks]
    assert types.count("NDO") == 7 and types.count("DSCStage") == 7
    assert types.count("TD") == 5
    assert {"Plant", "ChannelLinearization", "Decoupling", "Saturation", "LTI",
            "ChannelDisturbance", "UncertaintySchedule"} <= set(types)
    # the ground-truth monitor is logged but not part of the right-hand side
    assert any(model.leaves[c.leaf] == "truth" for c in model.pruned_calls)
    assert model.breakpoints() == [0.0, 150.0]


def test_tracking_and_inputs_across_the_switch_on(with_ndo):
    res, m = with_ndo
    assert m["max_abs_eV"] < 0.2, m
    assert m["max_abs_eh"] < 0.25, m
    assert m["beta_c_inside_limits"] and m["delta_e_inside_limits"]
    assert not m["beta_c_saturated"] and not m["delta_e_saturated"]
    # the references move as commanded and the vehicle follows them
    assert res["V_ref.y"][-1] == pytest.approx(4640.0, abs=0.05)
    assert res["plant.x[0]"][-1] == pytest.approx(res["V_ref.y"][-1], abs=0.01)


def test_observers_estimate_the_lumped_disturbances(with_ndo):
    _, m = with_ndo
    for lvl in LEVELS:
        ndo = m["ndo"][lvl]
        assert ndo["rms_disturbance"] > 0, lvl  # there is something to estimate at every level
        assert ndo["ratio"] < 0.2, (lvl, ndo)


def test_disturbances_are_zero_before_switch_on(with_ndo):
    res, _ = with_ndo
    pre = res.t < 150.0
    assert np.max(np.abs(res["truth.d"][pre])) < 1e-6
    assert np.max(np.abs(res["dist.d"][pre])) == 0.0


def test_observers_matter(with_ndo, without_ndo):
    _, on = with_ndo
    _, off = without_ndo
    # Before 150 s there is nothing to reject: identical tracking with or without.
    assert off["max_abs_eh_before"] == pytest.approx(on["max_abs_eh_before"], rel=1e-6)
    # After it, the errors grow several-fold without the disturbance compensation.
    assert off["max_abs_eh_after"] > 2.0 * on["max_abs_eh_after"]
    assert off["max_abs_eV_after"] > 5.0 * on["max_abs_eV_after"]


def test_main_job_writes_csv_figures_and_summary(fig1_file, tmp_path):
    model = fig1_file.build()
    summary = run_scenario(model, tmp_path, lambdas=[5.0], t_end=2.0,
                           solver=fig1_file.solver_settings().simulate_kwargs(),
                           echo=lambda s: None)
    run_dir = tmp_path / "lambda_5"
    header = (run_dir / "signals.csv").read_text().splitlines()[0].split(",")
    for col in ["t", "V", "h", "V_ref", "h_ref", "alpha", "gamma", "q", "beta_c", "delta_e"]:
        assert col in header
    for lvl in LEVELS:
        assert f"dhat_{lvl}" in header and f"dtrue_{lvl}" in header
    assert bs.SimulationResult.load(run_dir / "result.npz").t[-1] == pytest.approx(2.0)
    figs = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert len(figs) == 17 and figs[0].startswith("fig03") and figs[-1].startswith("fig19")
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["runs"]["Lambda=5%"]["status"] == "ok"
    assert summary["status"] == 0
