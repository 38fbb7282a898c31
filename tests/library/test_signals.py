"""Sources: the harness, their values, their breakpoints, and time series from files."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import chirp

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile, DiagramFileError
from blocksim.library import (
    Chirp,
    FromFile,
    Integrator,
    PiecewiseLinear,
    Pulse,
    Ramp,
    Sine,
    Square,
)
from blocksim.testing import check_block

from ._examples import EXAMPLES


def values(block, times) -> np.ndarray:
    f, p = block.output_function(), block.param_vector()
    return np.array([np.asarray(f(float(t), np.zeros(0), np.zeros(0), p), dtype=float)
                     for t in times])


@pytest.mark.parametrize("name", ["Sine", "Pulse", "Square", "Ramp", "Chirp",
                                  "PiecewiseLinear", "FromFile"])
def test_sources_pass_the_harness(name, tmp_path):
    check_block(EXAMPLES[name](tmp_path))


def test_sine_and_chirp_values():
    t = np.linspace(0.0, 7.0, 301)
    np.testing.assert_allclose(values(Sine(1.5, 2.0, 0.3, 0.1), t)[:, 0],
                               0.1 + 1.5 * np.sin(2.0 * t + 0.3), rtol=0, atol=1e-14)
    np.testing.assert_allclose(values(Chirp(2.0, 0.2, 3.0, 5.0), t)[:, 0],
                               2.0 * chirp(t, 0.2, 5.0, 3.0, method="linear", phi=-90),
                               rtol=0, atol=1e-12)


def test_pulse_edges_are_breakpoints_and_the_new_value_holds_at_them():
    b = Pulse(2.0, -1.0, 0.3, 0.25, 0.1)
    bps = b.breakpoints(b.param_vector())
    assert bps[:4] == pytest.approx([0.1, 0.175, 0.4, 0.475])
    y = values(b, bps[:200])[:, 0]
    np.testing.assert_array_equal(y, np.tile([2.0, -1.0], 100))
    assert values(b, [0.0, 0.09, 0.2, 0.45])[:, 0].tolist() == [-1.0, -1.0, -1.0, 2.0]
    sq = Square(1.5, 2.0)
    assert values(sq, [0.0, 0.99, 1.0, 1.5, 2.0])[:, 0].tolist() == [1.5, 1.5, -1.5, -1.5, 1.5]


@pytest.mark.parametrize("solver", ["RK45", "rk4"])
def test_integrals_of_discontinuous_sources_are_exact_thanks_to_breakpoints(solver):
    d = bs.Diagram("areas")
    for name, block in {"pulse": Pulse(2.0, 0.0, 0.3, 0.25, 0.1), "ramp": Ramp(2.0, 0.35, 1.0),
                        "pwl": PiecewiseLinear([0.2, 0.5, 0.5, 0.9], [0.0, 1.0, 3.0, -1.0])
                        }.items():
        d.add(name, block)
        d.add(f"i_{name}", Integrator())
        d.connect(f"{name}.y -> i_{name}.u")
    kw = {"rtol": 1e-10, "atol": 1e-12} if solver == "RK45" else {"dt": 0.01}
    res = bs.simulate(d, 1.2, solver=solver, **kw)
    assert res["i_pulse.y"][-1] == pytest.approx(4 * 0.075 * 2.0, abs=1e-9)  # at 0.1, 0.4, 0.7, 1
    assert res["i_ramp.y"][-1] == pytest.approx(1.2 + 0.85 ** 2, abs=1e-9)
    # 0 .. 0.2 at 0; the rise to 1; the fall from 3 to -1; -1 from 0.9 on
    pwl = 0.5 * 0.3 * 1.0 + 0.5 * 0.4 * (3.0 - 1.0) + (-1.0) * 0.3
    assert res["i_pwl.y"][-1] == pytest.approx(pwl, abs=1e-9)


def test_piecewise_linear_vector_and_hold():
    b = PiecewiseLinear([0.0, 1.0, 2.0], [[0.0, 10.0], [1.0, 20.0], [3.0, 0.0]])
    np.testing.assert_allclose(values(b, [-1.0, 0.5, 1.5, 9.0]),
                               [[0, 10], [0.5, 15], [2, 10], [3, 0]])
    h = PiecewiseLinear([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], hold=True)
    assert values(h, [0.5, 1.0, 1.99, 2.5])[:, 0].tolist() == [1.0, 2.0, 2.0, 3.0]
    assert h.breakpoints(h.param_vector()) == (0.0, 1.0, 2.0)


@pytest.mark.parametrize("times, vals, words", [
    ([0.0, 2.0, 1.0], [0, 1, 2], "must not decrease"),
    ([0.0, 1.0], [0, 1, 2], "values of shape"),
    ([0.0, 1.0, 1.0, 1.0], [0, 1, 2, 3], "at most two"),
])
def test_bad_series_are_refused(times, vals, words):
    with pytest.raises(DiagramError, match=words):
        PiecewiseLinear(times, vals)


DIAGRAM = """
[diagram]
name = "series"
[blocks.a]
type = "FromFile"
file = "{file}"
[blocks.b]
type = "FromFile"
file = "{file}"
method = "hold"
"""


def test_from_file_reads_csv_and_npz_beside_the_diagram(tmp_path):
    t = np.array([0.0, 0.5, 1.5, 2.0])
    y = np.column_stack([t * 2.0, -t])
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "s.csv").write_text("time,a,b\n" + "\n".join(
        f"{a!r},{b!r},{c!r}" for a, b, c in zip(t.tolist(), *y.T.tolist())))
    np.savez(tmp_path / "in" / "s.npz", t=t, y=y)
    for ref in ("in/s.csv", "in/s.npz"):
        (tmp_path / "d.toml").write_text(DIAGRAM.replace("{file}", ref))
        d = DiagramFile.read(tmp_path / "d.toml").diagram()
        a, b = d.blocks["a"], d.blocks["b"]
        assert a.output_ports["y"].shape == (2,)
        np.testing.assert_allclose(values(a, [1.0, 3.0]), [[2.0, -1.0], [4.0, -2.0]])
        np.testing.assert_allclose(values(b, [1.0]), [[1.0, -0.5]])
        assert a.breakpoints(a.param_vector()) == tuple(t.tolist())


def test_from_file_names_a_missing_file_and_its_block_line(tmp_path):
    (tmp_path / "d.toml").write_text(DIAGRAM.replace("{file}", "nope.csv"))
    with pytest.raises(DiagramFileError) as err:
        DiagramFile.read(tmp_path / "d.toml").diagram()
    assert err.value.line == 4 and "data file 'nope.csv' not found" in str(err.value)


def test_from_file_from_python_reads_relative_to_the_current_folder(tmp_path, monkeypatch):
    (tmp_path / "s.csv").write_text("0,1\n1,3\n")
    monkeypatch.chdir(tmp_path)
    assert values(FromFile("s.csv"), [0.5])[0, 0] == pytest.approx(2.0)
