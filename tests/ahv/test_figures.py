"""The main job's figures: line decimation, and the PNGs drawn without pyplot."""

from __future__ import annotations

import numpy as np
import pytest

from ahv_blocks.figures import BINS, FIGURES, decimate, plot_figures


def _binned(t, y, bins):
    b = np.minimum(((t - t[0]) * (bins / (t[-1] - t[0]))).astype(int), bins - 1)
    return {k: (y[b == k].min(), y[b == k].max()) for k in np.unique(b)}


def test_decimate_keeps_every_bins_extremes_and_ends():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 300.0, 30001)
    y = np.sin(0.3 * t) + 0.01 * rng.standard_normal(t.size)
    y[12345] = 5.0  # a spike must survive
    td, yd = decimate(t, y, bins=500)
    assert len(td) <= 4 * 500 and len(td) > 2 * 500
    assert np.all(np.diff(td) > 0)  # time order kept, no duplicates
    assert td[0] == t[0] and td[-1] == t[-1] and yd.max() == 5.0
    # The kept points are samples of the line, and span the same range in every bin.
    np.testing.assert_array_equal(yd, y[np.searchsorted(t, td)])
    assert _binned(td, yd, 500) == _binned(t, y, 500)


def test_decimate_leaves_short_lines_gaps_and_unsorted_times_alone():
    t = np.linspace(0.0, 1.0, 4 * BINS)
    y = np.cos(t)
    assert len(decimate(t, y)[0]) == len(t)
    t = np.linspace(0.0, 1.0, 40 * BINS)
    y = np.cos(t)
    y[100] = np.nan  # a gap drawn as a gap
    assert len(decimate(t, y)[1]) == len(t)
    back = t[::-1].copy()
    assert len(decimate(back, np.cos(back))[0]) == len(t)


@pytest.fixture
def runs():
    """Three synthetic runs with every column the figures draw."""
    t = np.linspace(0.0, 10.0, 20001)
    cols = {"t": t}
    names = {c for _, _, series, _ in FIGURES.values() for c, _, _ in series}
    for c in names:
        cols[c] = np.sin(t + len(c))
        cols[f"{c}_ref"] = np.sin(t)
        cols[f"dtrue_{c}"] = np.cos(t)
        cols[f"dhat_{c}"] = np.cos(t) + 1e-3
    cols["zhat_v2"], cols["zhat_h2"] = np.sin(t), np.cos(t)
    return {f"Lambda={lam}%": {k: v * (1 + lam / 100) for k, v in cols.items()}
            for lam in (5, 10, 15)}


def test_plot_figures_writes_all_pngs_and_leaves_pyplot_alone(runs, tmp_path):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    paths = plot_figures(runs, tmp_path)
    assert [p.name for p in paths] == [f"{FIGURES[n][0]}.png" for n in sorted(FIGURES)]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plt.get_fignums() == before  # no pyplot figure left open
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths)


def test_figure_pool_draws_the_same_pngs_as_plot_figures(runs, tmp_path):
    from ahv_blocks.figure_pool import FigurePool

    numbers = [7, 13]
    ref = plot_figures(runs, tmp_path / "ref", numbers=numbers)
    with FigurePool(numbers, workers=2) as pool:
        for label, cols in runs.items():
            pool.add(label, cols)
        got = pool.finish(tmp_path / "pool")
    assert [p.name for p in got] == [p.name for p in ref]
    for a, b in zip(ref, got, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_figure_pool_reports_a_worker_error(runs, tmp_path):
    from ahv_blocks.figure_pool import FigureError, FigurePool

    label, cols = next(iter(runs.items()))
    bad = {**cols, "beta_c": cols["beta_c"][:10]}  # shorter than t: decimate fails
    with FigurePool([7], workers=1) as pool:
        pool.add(label, bad)
        with pytest.raises(FigureError, match=r"figure worker \[7\]: IndexError"):
            pool.finish(tmp_path)


def test_a_forked_worker_reports_its_error_and_every_worker_ends(runs, tmp_path):
    import os

    from ahv_blocks.figure_pool import FigureError, FigurePool

    label, cols = next(iter(runs.items()))
    bad = {**cols, "beta_c": cols["beta_c"][:10]}  # Fig. 7's column: decimate fails
    # Figs. 3 and 7: two shares, the second (Fig. 7) drawn by the fork of the first worker.
    with FigurePool([3, 7], workers=2) as pool:
        assert [w.share for w in pool._workers] == [[3], [7]]
        first = pool._workers[0].proc
        pool.add(label, bad)
        with pytest.raises(FigureError, match=r"figure worker \[7\]: IndexError"):
            pool.finish(tmp_path)
    assert first.poll() is not None  # the first worker ended, after reaping its fork
    assert not os.path.exists(tmp_path / "fig07_throttle.png")


def test_the_pool_stops_without_finish(runs):
    from ahv_blocks.figure_pool import FigurePool

    pool = FigurePool([5, 6], workers=2)
    first = pool._workers[0].proc
    label, cols = next(iter(runs.items()))
    pool.add(label, cols)
    pool.close()  # every run failed, say: no figures asked for
    assert first.returncode == 0
