"""Cases the mutation suite found after the first round of fixes, each reproduced here.

* ``(-8) ** (1/3)`` in an ``Expression`` was NaN compiled and a complex-number error plain:
  both paths now compute the same IEEE value (NaN), reported as a non-finite value in that
  block at that time;
* ``subsystems.prefilter.parameters.tau = 1e118`` in ``example_sub.toml`` took 45 s: not
  because of the value (the instance overrides that default, and the run takes under a
  second on the plain path with either value); the time was the first compilation of the
  fast path (the generated module and the RK45 loop). These guard the value's part.

* ``[run] runner = "ahv.main_job"`` on a diagram without the AHV blocks said
  ``pi_loop: unknown parameter 'V_cmd.final'``: the message now names the file and the
  ``[run] runner`` line (exit 2), and the AHV runner says which parameters it needs before
  it starts its figure workers.

The evaluation budget (``max_rhs``) is in ``test_budget.py``.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim.cli import main
from blocksim.expr import power
from blocksim.library import Clock, Expression, Integrator

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(capsys, *args: str) -> tuple[int, str]:
    code = main(["run", *args, "--progress", "never"])
    return code, capsys.readouterr().err


# -- the power of a negative base ----------------------------------------------------------------
def root_diagram() -> bs.Diagram:
    d = bs.Diagram("cube_root")
    d.add("clk", Clock())
    d.add("f", Expression("(0.5 - u) ** (1/3) + (-8) ** 2", inputs={"u": 1}))
    d.add("int", Integrator())
    d.connect_all(["clk.y -> f.u", "f.y -> int.u"])
    return d


def test_a_real_power_of_a_negative_base_is_a_non_finite_value_plain():
    with pytest.raises(bs.SimulationError) as info:
        bs.simulate(root_diagram().build(), 1.0, solver="rk4", dt=0.01, fast=False)
    err = info.value
    assert (err.block, err.port) == ("f", "y")
    assert "non-finite value (NaN or Inf) in block 'f', y, at t = 0.5" in str(err)
    assert "complex" not in str(err)
    assert err.result.t[-1] == pytest.approx(0.5)


VALUES = (-8.0, -1.0, -0.0, 0.0, 0.5, 2.0, 1e300, -1e300, math.inf, -math.inf, math.nan)
EXPONENTS = (1 / 3, -1 / 3, 2.0, 3.0, -1.0, -2.0, 0.0, 400.0, -401.0, math.inf, math.nan)


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def test_power_is_ieee_and_never_raises():
    assert math.isnan(power(-8.0, 1 / 3))
    assert power(-8.0, 2.0) == 64.0 and power(-2.0, 3.0) == -8.0
    assert power(0.0, -1.0) == math.inf and power(-0.0, -1.0) == -math.inf
    assert power(10.0, 400.0) == math.inf and power(-10.0, 401.0) == -math.inf
    for a in VALUES:
        for b in EXPONENTS:
            got = power(a, b)
            assert isinstance(got, float), (a, b, got)
            with np.errstate(all="ignore"):
                assert same(got, float(np.power(a, b))), (a, b)


def test_both_paths_compute_the_same_power():
    pytest.importorskip("numba")
    from blocksim.backends.numba.convert import Converter

    block = Expression("u ** k", inputs={"u": 1}, params={"k": 0.5})
    plain = block.output_function()
    compiled = Converter().kernel(plain, "f.outputs")
    for a in VALUES:
        for b in EXPONENTS:
            u, p = np.array([a]), np.array([b])
            x = np.zeros(0)
            assert same(plain(0.0, x, [a], [b])[0], compiled(0.0, x, u, p)[0]), (a, b)


# -- the 45 s example_sub case: not the value ---------------------------------------------------
@pytest.mark.parametrize(("old", "new"), [
    ("parameters = { tau = 0.5 }", "parameters = { tau = 1e118 }"),  # the definition default
    ("prefilter_tau = 0.3", "prefilter_tau = 1e118"),  # the value the instance passes
])
def test_a_huge_prefilter_time_constant_is_an_ordinary_run(tmp_path, old, new):
    from blocksim.files import load_file

    shutil.copytree(DIAGRAMS / "lib", tmp_path / "lib")
    text = (DIAGRAMS / "example_sub.toml").read_text()
    assert text.count(old) == 1
    f = write(tmp_path, "sub.toml", text.replace(old, new))
    spec = load_file(f)
    r = bs.simulate(spec.build(), 10.0, fast=False, **spec.solver_settings().simulate_kwargs())
    assert r.meta["status"] == "ok" and r.meta["n_rhs"] < 2000
    assert np.isfinite(r.X).all()


# -- a runner that cannot run the diagram ---------------------------------------------------------
def test_a_runner_unfit_for_the_diagram_names_the_file_and_line(tmp_path, monkeypatch, capsys):
    pytest.importorskip("ahv_blocks")
    monkeypatch.chdir(tmp_path)
    shutil.copytree(DIAGRAMS / "lib", tmp_path / "lib")
    text = (DIAGRAMS / "example_sub.toml").read_text() + '\n[run]\nrunner = "ahv.main_job"\n'
    f = write(tmp_path, "sub.toml", text)
    line = text.splitlines().index('runner = "ahv.main_job"') + 1
    code, err = run_cli(capsys, str(f), "--out", "D", "--t-end", "0.05", "--no-fast")
    assert code == 2, err
    assert "Traceback" not in err
    assert f"sub.toml: [run] (line {line}): the scenario runner 'ahv.main_job' cannot run " \
           "this diagram: pi_loop: the AHV scenario needs the parameters V_cmd.final" in err
    assert not (tmp_path / "D" / "summary.json").exists()
