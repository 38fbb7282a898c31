"""The paper's Figures 3-19, drawn from the main job's runs (three Lambda curves per axis)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .disturbances import LEVELS

# number -> (file stem, title, [(column, label, unit)], kind)
# kind "plain": one axis with all columns; "ref": state with its reference;
# "ndo": estimate vs truth, and the estimation error below.
FIGURES: dict[int, tuple[str, str, list[tuple[str, str, str]], str]] = {
    3: ("fig03_velocity", "Responses of the velocity", [("V", "V", "m/s")], "ref"),
    4: ("fig04_altitude", "Responses of the altitude", [("h", "h", "m")], "ref"),
    5: ("fig05_attack_angle", "Responses of the attack angle", [("alpha_deg", "alpha", "deg")],
        "plain"),
    6: ("fig06_flight_path_angle", "Responses of the flight path angle",
        [("gamma_deg", "gamma", "deg")], "plain"),
    7: ("fig07_throttle", "Responses of the throttle setting", [("beta_c", "beta_c", "-")],
        "plain"),
    8: ("fig08_elevator", "Responses of the elevator deflection",
        [("delta_e_deg", "delta_e", "deg")], "plain"),
    9: ("fig09_virtual_laws_velocity", "Virtual control laws of the velocity subsystem",
        [("z_v1", "z_v1", "m/s^2"), ("z_v2", "z_v2", "m/s^3")], "plain"),
    10: ("fig10_virtual_laws_altitude", "Virtual control laws of the altitude subsystem",
         [("z_h1", "z_h1", "m/s"), ("z_h2", "z_h2", "m/s^2"), ("z_h3", "z_h3", "m/s^3")],
         "plain"),
    11: ("fig11_velocity_derivative", "Derivative of the velocity (v2 = V')",
         [("v2", "dv", "m/s^2")], "est"),
    12: ("fig12_altitude_derivative", "Derivative of the altitude (h2 = h')",
         [("h2", "dh", "m/s")], "est"),
}
for _k, _lvl in enumerate(LEVELS):
    FIGURES[13 + _k] = (f"fig{13 + _k:02d}_ndo_{_lvl}", f"Estimations of d_{_lvl}",
                        [(_lvl, f"d_{_lvl}", "")], "ndo")

_EST_OF = {"v2": "zhat_v2", "h2": "zhat_h2"}


#: Figure width and height per row of axes [in], and resolution of the PNGs [dpi].
WIDTH_IN, ROW_IN, DPI = 7.5, 2.6, 110
#: Time bins of :func:`decimate`: one per pixel column of the whole figure, so that a bin is
#: narrower than a pixel of the (narrower) axes (two per column drew the same pixels but for
#: antialiasing shades, at a fifth more drawing time).
BINS = round(WIDTH_IN * DPI)


def decimate(t: np.ndarray, y: np.ndarray, bins: int = BINS) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``(t, y)`` that matter at ``bins`` time bins: each bin's first, last,
    minimum and maximum, in time order.

    A figure cannot show more than a few values per pixel column; drawing the main job's
    30 001 points per line on 700 pixels only costs time (Agg stroking, and "best" legend
    placement tests every vertex against every candidate box). Within a bin narrower than a
    pixel the kept points span the same values, and each bin's first and last points keep the
    joins between bins, so the drawn line covers the same pixels; on Figs. 3-19 it differs
    from the full line by antialiasing shades only, and the legends land in the same places.
    Lines with non-finite values (gaps), unsorted times or too few points are returned as
    they are.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(t)
    if n <= 4 * bins or not (np.isfinite(y).all() and np.isfinite(t).all()):
        return t, y
    span = t[-1] - t[0]
    if not span > 0 or np.any(np.diff(t) < 0):
        return t, y
    b = np.minimum(((t - t[0]) * (bins / span)).astype(np.intp), bins - 1)
    starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])  # bins are contiguous: t is sorted
    counts = np.diff(np.r_[starts, n])
    keep = [starts, starts + counts - 1]
    for extreme in (np.minimum, np.maximum):
        # The first sample of each bin equal to the bin's extreme (no sort: O(n)).
        hit = np.flatnonzero(y == np.repeat(extreme.reduceat(y, starts), counts))
        keep.append(hit[np.r_[True, b[hit[1:]] != b[hit[:-1]]]])
    keep = np.unique(np.concatenate(keep))
    return t[keep], y[keep]


#: The shared layout of every figure [in]: margins around the axes and the gap between rows.
#: Fixed margins replace ``tight_layout`` (which lays every figure's text out once more to
#: measure it, about half of the drawing time); they fit the labels of Figs. 3-19.
LEFT_IN, RIGHT_IN, TOP_IN, BOTTOM_IN, GAP_IN = 0.85, 0.15, 0.5, 0.45, 0.3

#: zlib level of the PNGs (PIL's default is 6).
PNG_COMPRESS_LEVEL = 1

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def needed_columns(num: int) -> tuple[str, ...]:
    """The columns of a run that Figure ``num`` draws (``t`` first)."""
    _stem, _title, series, kind = FIGURES[num]
    names = ["t"]
    for col, _name, _unit in series:
        if kind == "ref":
            names += [col, f"{col}_ref"]
        elif kind == "est":
            names += [col, _EST_OF[col]]
        elif kind == "ndo":
            names += [f"dtrue_{col}", f"dhat_{col}"]
        else:
            names.append(col)
    return tuple(dict.fromkeys(names))


def figure_rows(num: int) -> int:
    """The number of axes (rows) of Figure ``num``."""
    _stem, _title, series, kind = FIGURES[num]
    return 2 if kind in ("ndo", "est", "ref") else len(series)


#: Ticks made with each axes (x, y): as many as Figs. 3-19 draw (x: 0 to 300 s, 9 with the
#: two beyond the limits; y: 5 to 9). A tick is about a dozen artists, about 1.5 ms each to
#: make: made with the figure, before the runs come in, not in the final draw.
TICKS_X, TICKS_Y = 9, 8


def new_figure(num: int) -> tuple[Any, np.ndarray]:
    """An empty Figure ``num`` on an Agg canvas, in the shared layout, with its grid, ticks,
    x label and title (everything that does not depend on the runs): ``(fig, axes)``."""
    from matplotlib.figure import Figure

    stem, title, _series, _kind = FIGURES[num]
    nrows = figure_rows(num)
    height = ROW_IN * nrows
    fig = Figure(figsize=(WIDTH_IN, height), dpi=DPI)
    _canvas_class()(fig)
    axes_h = (height - TOP_IN - BOTTOM_IN - GAP_IN * (nrows - 1)) / nrows
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False, gridspec_kw={
        "left": LEFT_IN / WIDTH_IN, "right": 1 - RIGHT_IN / WIDTH_IN,
        "top": 1 - TOP_IN / height, "bottom": BOTTOM_IN / height,
        "hspace": GAP_IN / axes_h})[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.xaxis.get_major_ticks(TICKS_X)
        ax.yaxis.get_major_ticks(TICKS_Y)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Fig. {num}. {title}", fontsize=10)
    return fig, axes


def warm_up() -> None:
    """Import what drawing a figure needs and load its font (a figure worker does this once,
    before it forks the others)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1.0, 1.0), dpi=DPI)
    _canvas_class()(fig)
    ax = fig.subplots()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="x")
    ax.legend(fontsize="x-small", loc="best")
    ax.set_ylabel("y")
    fig.suptitle("t", fontsize=10)
    fig.canvas.draw()


_CANVAS: list[type] = []


def _canvas_class() -> type:
    """The Agg canvas of the figures: one renderer per size and thread, shared by the
    figures drawn there (made once)."""
    if _CANVAS:
        return _CANVAS[0]
    # The Agg canvas directly, not pyplot: no global backend switch, no figure manager to
    # close, and the same output whatever backend an interactive session has selected.
    import threading

    from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg

    local = threading.local()

    class SharedRendererCanvas(FigureCanvasAgg):
        """An Agg canvas drawing with the renderer of its size that the figures drawn
        before it in this thread used: matplotlib keeps its text measurements per
        renderer, so the tick labels, legend entries and labels that Figs. 3-19 share
        (every x axis is 0 to 300 s) are measured once, not once per figure. The draw
        clears the renderer first: the pixels are those of a new one."""

        def get_renderer(self) -> RendererAgg:
            w, h = self.get_width_height(physical=True)
            key = (w, h, self.figure.dpi)
            shared = local.__dict__.setdefault("renderers", {})
            if key not in shared:
                shared[key] = RendererAgg(w, h, self.figure.dpi)
            self.renderer = shared[key]
            return self.renderer

    _CANVAS.append(SharedRendererCanvas)
    return SharedRendererCanvas


def add_run(num: int, axes: np.ndarray, index: int, label: str,
            cols: Mapping[str, np.ndarray]) -> None:
    """Draw run number ``index`` (``label``, its columns) into Figure ``num``'s axes."""
    _stem, _title, series, kind = FIGURES[num]
    c = _COLORS[index % len(_COLORS)]

    def xy(y: str | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return decimate(cols["t"], cols[y] if isinstance(y, str) else y)

    if kind == "ref":
        col, name, unit = series[0]
        axes[0].plot(*xy(col), color=c, label=f"{name} ({label})")
        if index == 0:
            axes[0].plot(*xy(f"{col}_ref"), "k--", lw=1, label=f"{name}_ref")
        axes[0].set_ylabel(f"{name} [{unit}]")
        axes[1].plot(*xy(cols[col] - cols[f"{col}_ref"]), color=c, label=label)
        axes[1].set_ylabel(f"{name} - {name}_ref [{unit}]")
    elif kind == "plain":
        for ax, (col, name, unit) in zip(axes, series, strict=True):
            ax.plot(*xy(col), color=c, label=f"{name} ({label})")
            ax.set_ylabel(f"{name} [{unit}]")
    elif kind == "est":
        col, name, unit = series[0]
        axes[0].plot(*xy(col), color=c, label=f"{name} ({label})")
        axes[0].plot(*xy(_EST_OF[col]), color=c, ls=":", label=f"est-{name}")
        axes[0].set_ylabel(f"{name} [{unit}]")
        axes[1].plot(*xy(cols[_EST_OF[col]] - cols[col]), color=c, label=label)
        axes[1].set_ylabel(f"err-{name} [{unit}]")
    else:  # ndo
        lvl = series[0][0]
        axes[0].plot(*xy(f"dtrue_{lvl}"), color=c, lw=1.2, label=f"d_{lvl}_ref ({label})")
        axes[0].plot(*xy(f"dhat_{lvl}"), color=c, ls="--", lw=1, label=f"est-d_{lvl}")
        axes[0].set_ylabel(f"d_{lvl}")
        axes[1].plot(*xy(cols[f"dhat_{lvl}"] - cols[f"dtrue_{lvl}"]), color=c, label=label)
        axes[1].set_ylabel(f"err-d_{lvl}")


def finish_figure(num: int, fig: Any, axes: np.ndarray, out_dir: Path) -> Path:
    """Legends of Figure ``num``; write its PNG atomically; its path."""
    stem = FIGURES[num][0]
    for ax in axes:
        ax.legend(fontsize="x-small", loc="best", ncol=2)
    path = out_dir / f"{stem}.png"
    tmp = path.with_name(f".{path.name}.tmp.png")
    # zlib level 1: a third less encoding time than PIL's default 6, files about 10 % larger
    fig.savefig(tmp, dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    tmp.replace(path)
    return path


def plot_figures(runs: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path,
                 numbers: list[int] | None = None) -> list[Path]:
    """Write PNGs of Figures 3-19 for ``runs`` (label -> columns); returns the paths.

    In this process, one figure after the other; :class:`ahv_blocks.figure_pool.FigurePool`
    draws the same figures in worker processes while the runs go on.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for num in numbers or sorted(FIGURES):
        fig, axes = new_figure(num)
        for ci, (label, cols) in enumerate(runs.items()):
            add_run(num, axes, ci, label, cols)
        paths.append(finish_figure(num, fig, axes, out_dir))
    return paths
