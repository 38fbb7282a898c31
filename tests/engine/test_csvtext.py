"""The compiled ``%.10g`` formatter writes the bytes Python's ``%`` writes."""

from __future__ import annotations

import numpy as np
import pytest

from blocksim.run import csvtext
from blocksim.run import results as results_mod

pytest.importorskip("numba")


def python_text(data: np.ndarray) -> bytes:
    fmt = ",".join(["%.10g"] * data.shape[1]) + "\n"
    return "".join(fmt % tuple(row) for row in data.tolist()).encode()


def edge_values() -> np.ndarray:
    special = [0.0, -0.0, 1e-5, 1e16, 123456789012.0, 1e-4, 5e-324, -1e-310, 2.2e-308,
               1.7976931348623157e308, np.inf, -np.inf, np.nan, 0.5, 1.5, 2.5, 12345678905.0,
               9.9999999995, 999999999.6, 9999999999.6, 99999.999995, 1e9, 1e10, 1e-300]
    vals = list(special)
    for x in range(-323, 308):  # either side of every power of ten, and its rounding edges
        v = 10.0 ** x
        vals += [v, np.nextafter(v, 0), np.nextafter(v, np.inf), v * (1 - 5e-11),
                 v * (1 - 4.9e-11), v * (1 - 5.1e-11), v * 9.9999999995]
    vals += [0.0] * (-len(vals) % 8)
    return np.array(vals).reshape(-1, 8)


def random_values() -> np.ndarray:
    rng = np.random.default_rng(7)
    parts = [
        rng.standard_normal((2000, 8)) * 10.0 ** rng.integers(-12, 14, (2000, 8)),
        rng.uniform(-1, 1, (2000, 8)) * 10.0 ** rng.integers(-324, 308, (2000, 8)),
        np.round(rng.standard_normal((2000, 8)) * 1e6) / 1e3,
        rng.integers(-10**12, 10**12, (2000, 8)).astype(float),
        rng.integers(0, 2**63 - 1, (2000, 8), dtype=np.int64).view(np.float64),  # any bits
    ]
    return np.vstack(parts)


@pytest.mark.parametrize("make", [edge_values, random_values])
def test_same_bytes_as_python(make):
    data = make()
    assert csvtext.format_rows(data) == python_text(data)


def test_rows_python_must_format_are_spliced_in():
    data = np.array([[1.0, 2.0], [np.nan, 3.0], [4.0, np.inf], [5.25, -6.5]])
    assert csvtext.format_rows(data) == b"1,2\nnan,3\n4,inf\n5.25,-6.5\n"


def test_write_csv_compiled_matches_savetxt(tmp_path):
    rng = np.random.default_rng(3)
    n = csvtext.COMPILED_MIN // 3 + 1000  # above the threshold: the compiled formatter
    cols = {"t": np.linspace(0.0, 300.0, n), "a": rng.standard_normal(n) * 1e-3,
            "b": np.where(rng.random(n) < 0.01, np.nan, rng.standard_normal(n) * 1e7)}
    path = results_mod.write_csv(tmp_path / "x.csv", cols)
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g",
               header=",".join(cols), comments="")
    assert path.read_bytes() == ref.read_bytes()
