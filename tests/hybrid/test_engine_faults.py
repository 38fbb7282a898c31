"""Failures inside the event loops (run/events.py): a raising block, a value outside a
function's domain and a solution too fast to follow end as the usual named failure (the
block named, the partial result kept; exit 1 from ``blocksim run``), within the adaptive
evaluation budget ``max_rhs``, as on the event-free paths of run/solvers.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from blocksim import cli
from blocksim.errors import SimulationError
from blocksim.files import DiagramFile

THERMOSTAT = Path(__file__).resolve().parents[2] / "diagrams" / "examples" / "thermostat.toml"
OUTSIDE = '[blocks.outside]\ntype = "Constant"\nvalue = "${T_out}"'


def thermostat_with(expr: str, tmp_path: Path) -> Path:
    """thermostat.toml with its outside temperature an ``Expression`` ``expr``."""
    text = THERMOSTAT.read_text()
    assert OUTSIDE in text
    path = tmp_path / "thermostat.toml"
    path.write_text(text.replace(OUTSIDE, f'[blocks.outside]\ntype = "Expression"\n'
                                          f'expr = "{expr}"'))
    return path


def run_file(path: Path, fast: bool, **solver: object) -> None:
    """Run the file with its [solver] settings, ``solver`` changed."""
    DiagramFile.read(path).simulate(fast=fast, **solver)


@pytest.mark.parametrize("solver", [{}, {"solver": "rk4", "dt": 1.0}])
@pytest.mark.parametrize("fast", [False, True])
def test_raising_expression_is_a_named_failure(tmp_path, fast, solver):
    path = thermostat_with("1/0", tmp_path)
    with pytest.raises(SimulationError) as info:
        run_file(path, fast, **solver)
    err = info.value
    assert err.block == "outside"
    assert "ZeroDivisionError" in str(err)
    assert err.result is not None


def test_raising_expression_exits_1_with_the_partial_result(tmp_path, capsys):
    path = thermostat_with("1/0", tmp_path)
    code = cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--no-fast"])
    out = capsys.readouterr()
    assert code == 1, out.err
    assert "block 'outside'" in out.err and "Traceback" not in out.err
    assert (tmp_path / "out" / "failed.npz").exists()


@pytest.mark.parametrize("fast", [False, True])
def test_overflowing_expression_is_a_named_non_finite_failure(tmp_path, fast):
    # exp(1000 t) overflows past t = 0.71 s: sin(inf) is a math domain error
    path = thermostat_with("sin(exp(1000*t))", tmp_path)
    with pytest.raises(SimulationError) as info:
        run_file(path, fast, max_rhs=20000)
    assert info.value.block == "outside"
    assert "non-finite" in str(info.value)


def test_fast_oscillation_ends_at_the_evaluation_budget(tmp_path):
    path = thermostat_with("5 + sin(1e7*t)", tmp_path)
    with pytest.raises(SimulationError) as info:
        run_file(path, False, max_rhs=3000)
    msg = str(info.value)
    assert "max_rhs = 3000" in msg and "RK45 stopped" in msg
    res = info.value.result
    assert res is not None and res.meta["n_rhs"] <= 3000 + 12
