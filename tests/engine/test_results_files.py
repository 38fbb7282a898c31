"""Result files other tools read: CSV read back, MAT (scipy.io), HDF5 (h5py), pandas, and
unknown extensions refused."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import blocksim as bs
from blocksim.run.result_files import ResultFormatError, matlab_names
from tests.engine.test_results import vector_oscillator


@pytest.fixture(scope="module")
def result() -> bs.SimulationResult:
    return bs.simulate(vector_oscillator(), 1.0, solver="rk4", dt=1e-3, log_dt=0.01)


def odd_values() -> bs.SimulationResult:
    """A result built by hand with the values text formats find hard."""
    t = np.array([0.0, 1e-300, 0.1, 1 / 3, 2.0])
    Y = np.array([[np.nan, 1.0, 2.0, -0.0],
                  [np.inf, -np.inf, 5e-324, 1e308],
                  [np.pi, -np.e, 123456789.123456789, 1e-5],
                  [1 / 7, 2 / 7, 3 / 7, 4 / 7],
                  [0.0, -1.0, 1e10, -1e-10]])
    X = Y[:, :2] * 2
    signals = {"a.y": ([0], (), "m"), "b.q": ([1, 2, 3], (3,), "rad"), "c.y[1]": ([2], (), None)}
    return bs.SimulationResult(t, Y, X, signals, {"a": (0, 2)}, ["a.x[0]", "a.x[1]"],
                               {"diagram": "odd", "solver": "rk4", "status": "ok",
                                "t_end": 2.0, "nested": {"k": [1, 2]}})


def at_10g(a: np.ndarray) -> np.ndarray:
    return np.array([float(f"{v:.10g}") for v in np.ravel(a)]).reshape(np.shape(a))


# -- CSV --------------------------------------------------------------------------------------
@pytest.mark.parametrize("units", [False, True])
def test_csv_reads_back_equal_to_10g(result, tmp_path, units):
    path = result.to_csv(tmp_path / "r.csv", units=units)
    back = bs.SimulationResult.load(path)
    np.testing.assert_array_equal(back.t, at_10g(result.t))
    assert back.signals == result.signals
    for name in result.signals:
        np.testing.assert_array_equal(back[name], at_10g(result[name]), err_msg=name)
        assert back[name].shape == result[name].shape
        assert back.unit(name) == (result.unit(name) if units else None)
    assert back.X.shape == (len(result), 0) and back.state_names == []
    assert back.meta["format"] == "csv"


def test_csv_of_hard_values_and_selections(tmp_path):
    res = odd_values()
    path = res.save(tmp_path / "odd.csv")  # save(".csv") is to_csv with units
    header = path.read_text().splitlines()[0]
    assert header == "t [s],a.y [m],b.q[0] [rad],b.q[1] [rad],b.q[2] [rad],c.y[1]"
    back = bs.SimulationResult.load(path)
    assert back.signals == ["a.y", "b.q", "c.y[1]"]
    for name in res.signals:
        np.testing.assert_array_equal(back[name], at_10g(res[name]))
    assert np.isnan(back["a.y"][0]) and np.signbit(back["b.q"][0, 2])
    assert back.unit("b.q") == "rad" and back.unit("c.y[1]") is None


def test_csv_of_a_result_with_no_samples(tmp_path):
    res = bs.SimulationResult(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 0)),
                              {"a.y": ([0, 1], (2,), None)}, {}, [])
    back = bs.SimulationResult.load(res.to_csv(tmp_path / "empty.csv"))
    assert len(back) == 0 and back["a.y"].shape == (0, 2)


@pytest.mark.parametrize("text, words", [
    ("", "line 1: a result CSV starts with the column 't'"),
    ("x,a\n1,2\n", "line 1: a result CSV starts with the column 't'"),
    ("t,a\n1,2\n3,abc\n", "abc"),
    ("t,a,b\n1,2\n", "2 values a row, but the header names 3 columns"),
])
def test_bad_csv_files_are_named(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ResultFormatError) as info:
        bs.SimulationResult.load(path)
    assert str(path) in str(info.value) and words in str(info.value), str(info.value)


# -- MAT ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [odd_values, None], ids=["odd-values", "oscillator"])
def test_mat_reads_back_exactly(result, tmp_path, make):
    from scipy.io import loadmat

    res = make() if make else result
    path = res.save(tmp_path / "r.mat")
    assert path.suffix == ".mat" and sorted(p.name for p in tmp_path.iterdir()) == ["r.mat"]
    back = bs.SimulationResult.load(path)
    np.testing.assert_array_equal(back.t, res.t)
    np.testing.assert_array_equal(back.Y, res.Y)
    np.testing.assert_array_equal(back.X, res.X)
    assert back.signals == res.signals and back.state_names == res.state_names
    assert back.meta == bs.SimulationResult.load(res.save(tmp_path / "ref.npz")).meta
    for name in res.signals:
        np.testing.assert_array_equal(back[name], res[name])
        assert back.unit(name) == res.unit(name)
    for block in ("a",) if make else ("p", "v"):
        np.testing.assert_array_equal(back.state(block), res.state(block))
    # what scipy (or MATLAB) sees
    m = loadmat(path, simplify_cells=True)
    np.testing.assert_array_equal(m["t"], res.t)
    np.testing.assert_array_equal(m["Y"], res.Y)
    names = list(m["signal_names"])
    assert names == res.signals
    for field, name in zip(matlab_names(names), names, strict=True):
        np.testing.assert_array_equal(np.reshape(m["signals"][field], (len(res), -1)),
                                      res[name].reshape(len(res), -1))


def test_matlab_names_are_valid_and_distinct():
    names = matlab_names(["plant.x[0]", "plant_x_0_", "1st", "_a", "x" * 80, "x" * 81])
    assert names[:4] == ["plant_x_0_", "plant_x_0__2", "s_1st", "s__a"]
    assert len(set(names)) == 6 and all(len(n) <= 63 and n[0].isalpha() for n in names)


def test_a_result_with_no_samples_round_trips_through_mat_and_npz(tmp_path):
    res = bs.SimulationResult(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 2)),
                              {"a.y": ([0, 1, 2], (3,), "m")}, {"a": (0, 2)}, ["x0", "x1"])
    for suffix in (".mat", ".npz"):
        back = bs.SimulationResult.load(res.save(tmp_path / f"e{suffix}"))
        assert back.Y.shape == (0, 3) and back.X.shape == (0, 2) and back["a.y"].shape == (0, 3)


def test_a_file_that_is_not_a_result_is_named(tmp_path):
    from scipy.io import savemat

    savemat(tmp_path / "other.mat", {"a": np.ones(3)})
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    (tmp_path / "junk.mat").write_bytes(b"\x00" * 200)
    for name, words in (("other.mat", "not a blocksim result"), ("junk.npz", "cannot be read"),
                        ("junk.mat", "cannot be read")):
        with pytest.raises(ResultFormatError) as info:
            bs.SimulationResult.load(tmp_path / name)
        assert name in str(info.value) and words in str(info.value), str(info.value)
    with pytest.raises(FileNotFoundError, match="no such result file"):
        bs.SimulationResult.load(tmp_path / "missing.mat")


# -- unknown extensions -------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["x.xyz", "x.txt", "x.npy", "x.MATLAB"])
def test_an_unknown_extension_names_the_supported_ones(result, tmp_path, name):
    for action in (result.save, bs.SimulationResult.load):
        with pytest.raises(ResultFormatError) as info:
            action(tmp_path / name)
        msg = str(info.value)
        assert name in msg and ".npz, .mat, .h5, .hdf5, .csv" in msg, msg
        assert isinstance(info.value, ValueError)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_path_without_a_suffix_is_saved_as_npz(result, tmp_path):
    assert result.save(tmp_path / "run").name == "run.npz"


# -- HDF5 (optional: h5py) ------------------------------------------------------------------------
@pytest.mark.parametrize("suffix, compress", [(".h5", None), (".hdf5", True)])
def test_hdf5_reads_back_exactly(tmp_path, suffix, compress):
    h5py = pytest.importorskip("h5py")
    res = odd_values()
    path = res.save(tmp_path / f"r{suffix}", compress=compress)
    back = bs.SimulationResult.load(path)
    np.testing.assert_array_equal(back.Y, res.Y)
    np.testing.assert_array_equal(back.X, res.X)
    np.testing.assert_array_equal(back.t, res.t)
    assert back.signals == res.signals and back.meta == bs.SimulationResult.load(
        res.save(tmp_path / "ref.npz")).meta
    assert back.unit("b.q") == "rad"
    with h5py.File(path, "r") as f:  # a part of the run, read without loading the rest
        np.testing.assert_array_equal(f["Y"][1:3, 1:4], res.Y[1:3, 1:4])
        assert (f["Y"].compression == "gzip") is bool(compress)


def test_hdf5_without_h5py_says_what_to_install(result, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "h5py", None)  # import h5py raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'blocksim\[hdf5\]'"):
        result.save(tmp_path / "r.h5")
    assert list(tmp_path.iterdir()) == []


# -- pandas (optional) -----------------------------------------------------------------------
def test_to_pandas(result):
    pytest.importorskip("pandas")
    df = result.to_pandas(["p.y", "m.y"])
    assert list(df.columns) == ["p.y", "m.y[0]", "m.y[1]"] and df.index.name == "t"
    np.testing.assert_array_equal(df.index.to_numpy(), result.t)
    np.testing.assert_array_equal(df["m.y[1]"].to_numpy(), result["m.y"][:, 1])


def test_to_pandas_without_pandas_says_so(result, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="needs pandas, which is not installed"):
        result.to_pandas()
