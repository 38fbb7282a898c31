"""The sample hits of a run: when each discrete rate is due, computed once before the run.

A rate with period ``T`` and offset ``o`` is due at ``o + k * T`` (computed as that product,
not by repeated addition, so that no round-off accumulates over a long run). The hits of all
rates are merged (times equal up to round-off are one hit) into a sorted array of times and
a matrix of due flags, one row per hit and one column per rate:

* ``0``: the rate is not due at this hit;
* ``1``: due: its leaves' outputs are evaluated live and latched, then their states updated;
* ``2``: only at ``t_start`` for a rate not due then: the held outputs get their initial
  values from the live kernels, no update.

The first row is always ``t_start`` (for a plan with rates).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from blocksim.errors import DiagramError

#: Most sample hits a run may have (the limit of fixed steps, :data:`settings.MAX_STEPS`).
MAX_HITS = 10**7


class HitCountError(DiagramError):
    """A rate that would have more hits than the run allows; names the block and period."""

    def __init__(self, message: str):
        super().__init__(message)
        self.setting = "t_end"


def _range(T: float, o: float, t0: float, t1: float) -> tuple[int, int]:
    k0 = math.ceil((t0 - o) / T - 1e-9)
    k1 = math.floor((t1 - o) / T + 1e-9)
    return k0, k1


def check_hit_count(rates: Sequence[Any], t0: float, t1: float,
                    limit: int = MAX_HITS) -> None:
    """Refuse a rate with more than ``limit`` hits over ``[t0, t1]``, naming its blocks,
    its period and the count."""
    for rate in rates:
        k0, k1 = _range(rate.period, rate.offset, t0, t1)
        count = max(0, k1 - k0 + 1)
        if count > limit:
            raise HitCountError(
                f"block {', '.join(repr(x) for x in rate.labels)}: sample period "
                f"{rate.period!r} s over the horizon [{t0!r}, {t1!r}] s means {count:.3g} "
                f"sample hits, more than the limit of {limit:.0e} (MAX_STEPS); choose a "
                "longer period or a shorter horizon")


def hit_schedule(rates: Sequence[Any], t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """The hit times over ``[t0, t1]`` and their due flags (see the module docstring).

    Returns ``(times, due)``: ``times`` sorted, float64; ``due`` int64 of shape
    ``(len(times), len(rates))``. Empty for no rates.
    """
    n_r = len(rates)
    if not n_r:
        return np.zeros(0), np.zeros((0, 0), dtype=np.int64)
    check_hit_count(rates, t0, t1)
    ts: list[np.ndarray] = []
    rs: list[np.ndarray] = []
    for r, rate in enumerate(rates):
        k0, k1 = _range(rate.period, rate.offset, t0, t1)
        k = np.arange(k0, k1 + 1, dtype=np.float64)
        t = rate.offset + k * rate.period
        ts.append(np.clip(t, t0, t1))
        rs.append(np.full(t.size, r, dtype=np.int64))
    t_all = np.concatenate(ts)
    r_all = np.concatenate(rs)
    order = np.argsort(t_all, kind="stable")
    t_all, r_all = t_all[order], r_all[order]
    tol = hit_tolerance(rates)
    new = np.concatenate([[True], np.diff(t_all) > tol]) if t_all.size else np.zeros(0, bool)
    group = np.cumsum(new) - 1
    n = int(group[-1]) + 1 if t_all.size else 0
    times = t_all[new]
    due = np.zeros((n, n_r), dtype=np.int64)
    due[group, r_all] = 1
    if n and abs(times[0] - t0) <= tol:
        times[0] = t0
        row0 = due[0]
        row0[row0 == 0] = 2
    else:
        times = np.concatenate([[t0], times])
        due = np.concatenate([np.full((1, n_r), 2, dtype=np.int64), due])
    if abs(times[-1] - t1) <= tol:
        times[-1] = t1
    return times, due


def snap_to_hits(t_log: np.ndarray, hits: np.ndarray, tol: float) -> np.ndarray:
    """``t_log`` with every time within ``tol`` of a hit replaced by the hit's time (a log
    time equal to a hit up to round-off is logged after that hit, as the hit is)."""
    if not len(hits) or not len(t_log):
        return t_log
    pos = np.clip(np.searchsorted(hits, t_log), 1, max(len(hits) - 1, 1))
    lo = hits[np.minimum(pos - 1, len(hits) - 1)]
    hi = hits[np.minimum(pos, len(hits) - 1)]
    near = np.where(np.abs(t_log - lo) <= np.abs(hi - t_log), lo, hi)
    return np.where(np.abs(near - t_log) <= tol, near, t_log)


def hit_tolerance(rates: Sequence[Any]) -> float:
    """Times closer than this are one hit (a billionth of the shortest period)."""
    return 1e-9 * min(rate.period for rate in rates) if len(rates) else 0.0


def nearest_rows(grid: np.ndarray, times: np.ndarray) -> np.ndarray:
    """For each point of ``grid``, the index of the hit at it (nearest, within round-off),
    or -1: the fixed-step loops call ``hit`` at those grid points."""
    rows = np.full(len(grid), -1, dtype=np.int64)
    if not len(times):
        return rows
    pos = np.clip(np.searchsorted(grid, times), 1, len(grid) - 1)
    near = np.where(times - grid[pos - 1] <= grid[pos] - times, pos - 1, pos)
    rows[near] = np.arange(len(times))
    return rows


__all__ = ["MAX_HITS", "HitCountError", "check_hit_count", "hit_schedule", "hit_tolerance",
           "nearest_rows", "snap_to_hits"]
