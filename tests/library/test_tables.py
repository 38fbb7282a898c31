"""Lookup tables: the harness, scipy's interpolators, extrapolation modes, data files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline, RegularGridInterpolator

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.files import DiagramFile, DiagramFileError
from blocksim.library import Clock, Integrator, LookupTable1D, LookupTable2D, LookupTableND
from blocksim.testing import check_block

RNG = np.random.default_rng(15)
X1 = np.sort(RNG.uniform(-3.0, 3.0, 7))
X2 = np.sort(RNG.uniform(-2.0, 4.0, 5))
X3 = np.array([-0.5, 0.4, 1.0])
V2 = RNG.normal(size=(7, 5))
V3 = RNG.normal(size=(7, 5, 3))


def evaluate(block, points: np.ndarray) -> np.ndarray:
    """The block's kernel at each row of ``points`` (its flat input)."""
    f, p, x = block.output_function(), block.param_vector(), np.zeros(0)
    return np.array([f(0.0, x, np.atleast_1d(q), p)[0] for q in points])


@pytest.mark.parametrize("make", [
    lambda: LookupTable1D(X1, V2[:, 0]),
    lambda: LookupTable1D(X1, V2[:, 0], method="nearest", extrapolation="linear"),
    lambda: LookupTable1D(X1, V2[:, 0], method="cubic"),
    lambda: LookupTable1D(X1, V2[:, 0], method="cubic", extrapolation="linear"),
    lambda: LookupTable2D(X1, X2, V2),
    lambda: LookupTable2D(X1, X2, V2, extrapolation="linear"),
    lambda: LookupTable2D(X1, X2, V2, method="nearest"),
    lambda: LookupTableND([X1, X2, X3], V3),
    lambda: LookupTableND([X1, X2, X3], V3, extrapolation="linear"),
], ids=["1d", "1d-nearest", "1d-cubic", "1d-cubic-extrapolated", "2d", "2d-extrapolated",
        "2d-nearest", "3d", "3d-extrapolated"])
def test_tables_pass_the_harness(make):
    report = check_block(make(), u_scale=4.0)
    assert report.jacobian_checked


def test_2d_table_equals_regular_grid_interpolator_on_10000_points():
    pts = np.column_stack([RNG.uniform(X1[0], X1[-1], 10_000),
                           RNG.uniform(X2[0], X2[-1], 10_000)])
    ours = evaluate(LookupTable2D(X1, X2, V2), pts)
    ref = RegularGridInterpolator((X1, X2), V2)(pts)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_2d_linear_extrapolation_and_clip_against_scipy():
    pts = np.column_stack([RNG.uniform(-6, 6, 2000), RNG.uniform(-5, 7, 2000)])
    ref = RegularGridInterpolator((X1, X2), V2, bounds_error=False, fill_value=None)
    np.testing.assert_allclose(evaluate(LookupTable2D(X1, X2, V2, extrapolation="linear"),
                                        pts), ref(pts), rtol=0, atol=1e-11)
    clipped = np.column_stack([np.clip(pts[:, 0], X1[0], X1[-1]),
                               np.clip(pts[:, 1], X2[0], X2[-1])])
    np.testing.assert_allclose(evaluate(LookupTable2D(X1, X2, V2), pts), ref(clipped),
                               rtol=0, atol=1e-12)


def test_nd_linear_and_nearest_equal_scipy():
    pts = np.column_stack([RNG.uniform(X1[0], X1[-1], 2000), RNG.uniform(X2[0], X2[-1], 2000),
                           RNG.uniform(-0.5, 1.0, 2000)])
    for method in ("linear", "nearest"):
        ref = RegularGridInterpolator((X1, X2, X3), V3, method=method)(pts)
        ours = evaluate(LookupTableND([X1, X2, X3], V3, method=method), pts)
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12, err_msg=method)


def test_cubic_1d_is_the_hermite_spline_of_numpy_gradient_slopes():
    y = V2[:, 1]
    q = RNG.uniform(X1[0], X1[-1], 2000)
    ref = CubicHermiteSpline(X1, y, np.gradient(y, X1))(q)
    np.testing.assert_allclose(evaluate(LookupTable1D(X1, y, method="cubic"), q), ref,
                               rtol=0, atol=1e-12)


def test_error_extrapolation_stops_the_run_naming_block_port_and_time():
    d = bs.Diagram("range")
    d.add("c", Clock())
    d.add("tab", LookupTable1D([0.0, 1.0], [0.0, 2.0], extrapolation="error"))
    d.add("i", Integrator())
    d.connect("c.y -> tab.u")
    d.connect("tab.y -> i.u")
    for fast in (False, True):
        with pytest.raises(bs.SimulationError) as err:
            bs.simulate(d, 2.0, solver="rk4", dt=0.01, fast=fast)
        e = err.value
        assert (e.block, e.port) == ("tab", "y")
        assert 1.0 < e.time <= 1.01
        assert "left the table's range [0, 1]" in str(e)
        assert e.result.t[-1] == pytest.approx(1.0)  # what was computed is kept


@pytest.mark.parametrize("kwargs, words", [
    ({"breakpoints": [0.0, 0.0, 1.0], "values": [1, 2, 3]}, "strictly increasing"),
    ({"breakpoints": [0.0, 1.0], "values": [1, 2, 3]}, "values have shape"),
    ({"breakpoints": [0.0, 1.0], "values": [1, 2], "method": "spline"}, "method must be"),
    ({"breakpoints": [0.0, 1.0]}, "give breakpoints and values"),
])
def test_bad_tables_are_refused(kwargs, words):
    with pytest.raises(DiagramError, match=words):
        LookupTable1D(**kwargs)


def test_cubic_is_refused_in_2d():
    with pytest.raises(DiagramError, match="cubic"):
        LookupTable2D(X1, X2, V2, method="cubic")


# -- data files beside the diagram -------------------------------------------------------------
DIAGRAM = """
wires = ["c.y -> t1.u", "c.y -> t2.u1", "c.y -> t2.u2", "c.y -> tn.u[0]", "c.y -> tn.u[1]"]
[diagram]
name = "tables"
[blocks.c]
type = "Clock"
[blocks.t1]
type = "LookupTable1D"
file = "{t1}"
[blocks.t2]
type = "LookupTable2D"
file = "data/t2.csv"
[blocks.tn]
type = "LookupTableND"
file = "data/t2.npz"
ndim = 2
"""


def write_tables(folder: Path) -> None:
    (folder / "data").mkdir()
    (folder / "t1.csv").write_text("alpha,CL\n# comment\n0, 0\n1, 0.5\n2, 3\n")
    head = ",".join(["", *map(repr, X2.tolist())])
    body = [",".join(map(repr, [float(X1[i]), *V2[i].tolist()])) for i in range(len(X1))]
    (folder / "data" / "t2.csv").write_text("\n".join([head, *body]) + "\n")
    np.savez(folder / "data" / "t2.npz", breakpoints1=X1, breakpoints2=X2, values=V2)


def test_tables_read_from_csv_and_npz_beside_the_diagram(tmp_path):
    write_tables(tmp_path)
    (tmp_path / "d.toml").write_text(DIAGRAM.replace("{t1}", "t1.csv"))
    d = DiagramFile.read(tmp_path / "d.toml").diagram()
    x = np.array([0.5])
    assert evaluate(d.blocks["t1"], x[None, :])[0] == pytest.approx(0.25)
    pts = np.column_stack([RNG.uniform(X1[0], X1[-1], 50), RNG.uniform(X2[0], X2[-1], 50)])
    ref = RegularGridInterpolator((X1, X2), V2)(pts)
    np.testing.assert_allclose(evaluate(d.blocks["t2"], pts), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(evaluate(d.blocks["tn"], pts), ref, rtol=0, atol=1e-12)


def test_a_table_file_outside_the_diagram_folder_is_refused_unless_allowed(tmp_path):
    top = tmp_path / "project"
    top.mkdir()
    write_tables(top)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "t1.csv").write_text("0,0\n1,1\n")
    (top / "d.toml").write_text(DIAGRAM.replace("{t1}", "../elsewhere/t1.csv"))
    with pytest.raises(DiagramFileError) as err:
        DiagramFile.read(top / "d.toml").diagram()
    msg = str(err.value)
    assert "outside the diagram's folder" in msg and "--allow-path" in msg
    assert err.value.line == 7 and "[blocks.t1]" in msg  # the block's table
    d = DiagramFile.read(top / "d.toml", allow_paths=[outside]).diagram()
    assert evaluate(d.blocks["t1"], np.array([[0.5]]))[0] == pytest.approx(0.5)


def test_cli_reports_a_bad_table_file_with_exit_2(tmp_path):
    write_tables(tmp_path)
    (tmp_path / "t1.csv").write_text("0,0\n1,x\n")
    (tmp_path / "d.toml").write_text(DIAGRAM.replace("{t1}", "t1.csv"))
    r = subprocess.run([sys.executable, "-m", "blocksim", "check", str(tmp_path / "d.toml")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2
    assert "t1.csv, line 2: 'x' is not a number" in r.stderr
    assert "d.toml" in r.stderr and "Traceback" not in r.stderr


def test_hostile_data_files_are_refused(tmp_path, monkeypatch):
    import blocksim.library.datafiles as datafiles

    monkeypatch.chdir(tmp_path)
    np.savez_compressed("big.npz", breakpoints=np.arange(2.0), values=np.zeros(2),
                        pad=np.zeros(100_000))
    monkeypatch.setattr(datafiles, "MAX_DATA_BYTES", 50_000)
    with pytest.raises(DiagramError, match="unpacks to"):
        LookupTable1D(file="big.npz")
    (tmp_path / "obj.npz").write_bytes(b"not a zip")
    with pytest.raises(DiagramError, match="not a readable .npz"):
        LookupTable1D(file="obj.npz")
    (tmp_path / "t.txt").write_text("0,0\n1,1\n")
    with pytest.raises(DiagramError, match=r"must end in \.csv or \.npz"):
        LookupTable1D(file="t.txt")
    (tmp_path / "folder.csv").mkdir()
    with pytest.raises(DiagramError, match="not a regular file"):
        LookupTable1D(file="folder.csv")


def test_a_table_in_a_subsystem_file_is_read_beside_that_file(tmp_path):
    top = tmp_path / "project"
    top.mkdir()
    (top / "lib").mkdir()
    (top / "lib" / "aero.csv").write_text("0,1\n2,5\n")
    (top / "lib" / "aero.toml").write_text(
        'wires = ["c.y -> cl.u"]\n[blocks.c]\ntype = "Clock"\n'
        '[blocks.cl]\ntype = "LookupTable1D"\nfile = "aero.csv"\n')
    (top / "top.toml").write_text('[blocks.aero]\ntype = "subsystem"\n'
                                       'file = "lib/aero.toml"\n')
    d = DiagramFile.read(top / "top.toml").diagram()
    assert evaluate(d.blocks["aero"].blocks["cl"], np.array([[1.0]]))[0] == pytest.approx(3.0)
    # and one that climbs out of the top diagram's folder is refused
    (top / "lib" / "aero.toml").write_text(
        'wires = ["c.y -> cl.u"]\n[blocks.c]\ntype = "Clock"\n'
        '[blocks.cl]\ntype = "LookupTable1D"\nfile = "../../aero.csv"\n')
    (tmp_path / "aero.csv").write_text("0,1\n2,5\n")
    with pytest.raises(DiagramFileError, match="outside the diagram's folder"):
        DiagramFile.read(top / "top.toml").diagram()
