"""BandLimitedWhiteNoise: Simulink's scaling (variance = power / Ts), a seeded counter-based
sequence that is the same on every path and varies with the seed."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.errors import DiagramError
from blocksim.library import BandLimitedWhiteNoise
from blocksim.library.noise import gaussian, mix32, mul32
from blocksim.run.batch import simulate_batch

POWER, TS = 0.02, 1e-3  # variance power / Ts = 20


def noise_diagram(seed: int = 3, shape=None) -> bs.Diagram:
    d = bs.Diagram("noise")
    d.add("n", BandLimitedWhiteNoise(POWER, TS, seed=seed, shape=shape))
    return d


@pytest.fixture(scope="module")
def long_run():
    pytest.importorskip("numba")
    # 100 s at 1 ms: 100,001 hits, each logged (the compiled path; plain = compiled is below)
    return bs.simulate(noise_diagram(), 100.0, solver="rk4", dt=TS, log_dt=TS, fast=True)


def test_sample_variance_is_power_over_ts_within_two_percent(long_run):
    y = long_run["n.y"]
    assert y.size >= 100_000
    var = float(np.var(y))
    assert abs(var / (POWER / TS) - 1.0) < 0.02, var
    sigma = np.sqrt(POWER / TS)
    assert abs(float(np.mean(y))) < 5 * sigma / np.sqrt(y.size)
    # white: the lag-1 and lag-10 correlations are within 5 standard errors of zero
    z = (y - y.mean()) / y.std()
    for lag in (1, 10):
        assert abs(float(np.mean(z[:-lag] * z[lag:]))) < 5 / np.sqrt(y.size)
    # Gaussian: the fraction beyond one sigma is 31.73 %
    assert abs(float(np.mean(np.abs(z) > 1.0)) - 0.3173) < 0.005


def test_held_between_hits_and_each_hit_a_new_value():
    res = bs.simulate(noise_diagram(), 0.05, solver="rk4", dt=TS / 4, log_dt=TS / 4)
    y = res["n.y"]
    k = np.floor(res.t / TS + 1e-9).astype(int)
    expected = np.sqrt(POWER / TS) * np.array([gaussian(3, int(j), 0) for j in k])
    np.testing.assert_array_equal(y, expected)
    assert np.unique(y).size == k.max() + 1


def test_plain_compiled_and_batched_are_bit_identical(long_run):
    plain = bs.simulate(noise_diagram(), 1.0, solver="rk4", dt=TS, log_dt=TS, fast=False)
    np.testing.assert_array_equal(plain["n.y"], long_run["n.y"][:plain.t.size])
    seeds = np.arange(4.0)
    for fast in (False, True):
        br = simulate_batch(noise_diagram(), 1.0, params={"n.seed": seeds}, solver="rk4",
                            dt=TS, log_dt=TS, fast=fast, min_batch=1)
        rows = br.stack("n.y")
        for j, s in enumerate(seeds):
            single = bs.simulate(noise_diagram(int(s)), 1.0, solver="rk4", dt=TS, log_dt=TS,
                                 fast=False)
            np.testing.assert_array_equal(rows[j], single["n.y"])
    # different seeds, different sequences
    assert not np.array_equal(rows[0], rows[1])


def test_vector_elements_are_independent_sequences():
    res = bs.simulate(noise_diagram(shape=3), 2.0, solver="rk4", dt=TS, log_dt=TS)
    y = res["n.y"]
    assert y.shape[1] == 3
    c = np.corrcoef(y.T)
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 5 / np.sqrt(y.shape[0]))


def test_the_integer_hash_is_exact_32_bit_arithmetic():
    rng = np.random.default_rng(0)
    for a, c in rng.integers(0, 2 ** 32, size=(200, 2)).tolist():
        assert mul32(a, c) == (a * c) % 2 ** 32
    # a bijection on a sample: no collisions among 2^16 consecutive inputs
    assert len({mix32(i) for i in range(2 ** 16)}) == 2 ** 16


def test_bad_parameters_are_refused():
    with pytest.raises(DiagramError, match="seed"):
        BandLimitedWhiteNoise(1.0, 0.1, seed=-1)
    with pytest.raises(DiagramError, match="seed"):
        BandLimitedWhiteNoise(1.0, 0.1, seed=1.5)
    with pytest.raises(DiagramError, match="power"):
        BandLimitedWhiteNoise(-1.0, 0.1)
    with pytest.raises(DiagramError, match="period"):
        BandLimitedWhiteNoise(1.0, 0.0)
