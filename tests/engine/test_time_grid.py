"""The fixed-step grid: merged extra times equal the definition by sorting everything again
(np.unique, then round-off neighbours merged), on random grids, extra times and round-off
cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blocksim.run.settings import time_grid


def grid_by_definition(t0: float, t1: float, dt: float, extra: list[float]) -> np.ndarray:
    """Every point sorted again with np.unique, then points within 1e-9 dt of the one before
    dropped, the last set to t1."""
    n = int(math.floor((t1 - t0) / dt + 1e-9))
    grid = t0 + dt * np.arange(n + 1)
    pts = [t for t in extra if t0 < t < t1]
    grid = np.unique(np.concatenate([grid, pts, [t1]]))
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9 * dt])]
    grid[-1] = t1
    return grid


@pytest.mark.parametrize("seed", range(40))
def test_merged_grid_equals_the_sorted_definition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t0 = float(rng.choice([0.0, -1.5, 2.25, rng.uniform(-10, 10)]))
    dt = float(rng.choice([1e-3, 0.1, 0.3, 1 / 3, rng.uniform(1e-3, 0.5)]))
    t1 = t0 + float(rng.choice([dt * rng.integers(1, 200), rng.uniform(dt, 50 * dt), 0.3]))
    k = int(rng.integers(0, 60))
    extra = list(rng.uniform(t0 - dt, t1 + dt, k))
    # log times on their own grid (round-off neighbours of grid points), duplicates, the ends
    extra += [t0 + 0.05 * j for j in range(int((t1 - t0) / 0.05))]
    extra += list(rng.choice(extra, min(5, len(extra)))) if extra else []
    extra += [t0, t1, math.nextafter(t1, -math.inf)]
    got = time_grid(t0, t1, dt, np.asarray(extra))
    want = grid_by_definition(t0, t1, dt, extra)
    assert got.tobytes() == want.tobytes()


def test_a_grid_whose_last_regular_point_passes_the_end_by_round_off() -> None:
    # 0.1 * 3 = 0.30000000000000004 > 0.3
    for extra in ([], [0.15], [0.3]):
        got = time_grid(0.0, 0.3, 0.1, extra)
        assert got.tobytes() == grid_by_definition(0.0, 0.3, 0.1, extra).tobytes()
        assert got[-1] == 0.3 and np.all(np.diff(got) > 0)
