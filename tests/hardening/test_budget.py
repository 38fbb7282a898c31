"""Found by the mutation suite: an adaptive run whose step keeps shrinking.

* ``sin(exp(1000 t))`` under RK45 never finished: runs now have an evaluation budget
  (``max_rhs``, default ``MAX_RHS`` = 10^6) and a smallest step (the time resolution), and
  stop past either as failed, the samples kept, naming the solver, the time reached, the
  step size and the budget; also with events (the thermostat with a stiff room lag).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim.cli import main
from blocksim.library import Clock, Expression, Integrator
from blocksim.run.settings import MAX_RHS, MAX_RHS_LIMIT, MAX_STEPS, RunSettings, SettingError

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"

SHRINKING = """\
wires = ["clk.y -> f.u", "f.y -> int.u"]

[diagram]
name = "shrinking"

[blocks.clk]
type = "Clock"

[blocks.f]
type = "Expression"
expr = "sin(exp(1000*(u - t0)))"
inputs = {{ u = 1 }}
params = {{ t0 = {t0} }}

[blocks.int]
type = "Integrator"

[solver]
method = "RK45"
t_start = {t0}
t_end = {t1}
{extra}
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(capsys, *args: str) -> tuple[int, str]:
    code = main(["run", *args, "--progress", "never"])
    return code, capsys.readouterr().err


# -- the evaluation budget -----------------------------------------------------------------------
def test_the_default_budget_is_stated_and_checked():
    assert MAX_RHS == MAX_STEPS // 10 == 10**6
    assert RunSettings("RK45", 0.0, 1.0).check().max_rhs == MAX_RHS
    for bad in (0, -1, 2.5, math.nan, math.inf, "many", MAX_RHS_LIMIT + 1, True):
        with pytest.raises(SettingError, match="max_rhs") as info:
            RunSettings("RK45", 0.0, 1.0, max_rhs=bad).check()
        assert info.value.setting == "max_rhs"
    assert RunSettings("RK45", 0.0, 1.0, max_rhs=1e6).check().max_rhs == 1e6


def test_a_shrinking_step_stops_at_the_budget_from_the_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, "s.toml", SHRINKING.format(t0=0.0, t1=1.0, extra="max_rhs = 3000"))
    code, err = run_cli(capsys, str(f), "--out", "D", "--no-fast")
    assert code == 1, err
    assert "Traceback" not in err
    assert "s.toml: RK45 stopped at t = " in err
    assert "more than its budget max_rhs = 3000" in err and "its last step was" in err
    failed = json.loads((tmp_path / "D" / "failed.json").read_text())
    assert failed["status"] == "failed" and failed["samples"] > 0
    with np.load(tmp_path / "D" / "failed.npz") as z:
        t = z["t"]
    assert len(t) == failed["samples"] and 0.0 < t[-1] < 0.02


def test_the_budget_from_the_command_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, "s.toml", SHRINKING.format(t0=0.0, t1=1.0, extra=""))
    code, err = run_cli(capsys, str(f), "--out", "D", "--no-fast", "--max-rhs", "2e3")
    assert code == 1 and "max_rhs = 2000" in err, err
    with pytest.raises(SystemExit) as info:  # argparse refuses it, as the console does
        run_cli(capsys, str(f), "--out", "D", "--no-fast", "--max-rhs", "0")
    assert info.value.code == 2
    assert "argument --max-rhs: '0' is not a whole number of at least 1" in capsys.readouterr().err


def test_a_bad_budget_in_the_file_names_its_line(tmp_path, capsys):
    text = SHRINKING.format(t0=0.0, t1=1.0, extra="max_rhs = 2.5")
    f = write(tmp_path, "s.toml", text)
    line = text.splitlines().index("max_rhs = 2.5") + 1
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"s.toml: [solver] (line {line}): max_rhs must be a whole number" in err, err


def test_the_budget_holds_in_the_api():
    d = bs.Diagram("shrink")
    d.add("clk", Clock())
    d.add("f", Expression("sin(exp(1000*u))", inputs={"u": 1}))
    d.add("int", Integrator())
    d.connect_all(["clk.y -> f.u", "f.y -> int.u"])
    with pytest.raises(bs.SimulationError, match="RK23 stopped at t = .*max_rhs = 500") as info:
        bs.simulate(d.build(), 1.0, solver="RK23", max_rhs=500, fast=False)
    r = info.value.result
    assert r.meta["status"] == "failed" and 500 < r.meta["n_rhs"] <= 520
    assert len(r.t) > 0 and np.isfinite(r.X).all()


def test_a_step_below_the_time_resolution_stops_the_run(tmp_path, monkeypatch, capsys):
    # At t = 1e6 s the time resolution is 1e-6 s: the oscillation outruns it quickly.
    monkeypatch.chdir(tmp_path)
    f = write(tmp_path, "s.toml", SHRINKING.format(t0=1e6, t1=1e6 + 1, extra=""))
    code, err = run_cli(capsys, str(f), "--out", "D", "--no-fast")
    assert code == 1, err
    assert "RK45 stopped at t = 1000000.00" in err
    assert "below the time resolution of the run (1e-06 s)" in err
    assert (tmp_path / "D" / "failed.npz").exists()


def test_a_stiff_mode_in_a_diagram_with_events_stops_at_the_time_resolution(tmp_path, capsys):
    # The thermostat's room lag 1 / (tau s + 2^63 - 1): a pole at -2.6e15 1/s. RK45 with the
    # relay's events took its steps ever smaller and did not finish in minutes.
    text = (DIAGRAMS / "examples" / "thermostat.toml").read_text()
    assert text.count('den = ["${tau}", 1.0]') == 1
    f = write(tmp_path, "thermostat.toml",
              text.replace('den = ["${tau}", 1.0]', 'den = ["${tau}", 9223372036854775807]'))
    code, err = run_cli(capsys, str(f), "--out", str(tmp_path / "D"), "--no-fast",
                        "--t-end", "0.05")
    assert code == 1, err
    assert "RK45 stopped at t = " in err and "below the time resolution of the run" in err
    assert (tmp_path / "D" / "failed.npz").exists()
