"""Run settings: one object for the solver, its step or tolerances, the horizon and logging.

:class:`RunSettings` is what :func:`blocksim.simulate`, :func:`blocksim.run.batch.simulate_batch`,
the integrators, a diagram file's ``[solver]`` table and a campaign's ``[solver]`` table all
use. The keyword arguments of ``simulate(...)`` build one; a file's table is read into one
(its key ``method`` is the field ``solver``). :meth:`RunSettings.times` turns the settings and
the model's breakpoints into the run's time points (log times, pieces between breakpoints,
the fixed-step grid), decided once before the run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.run.hits import hit_schedule, hit_tolerance, snap_to_hits
from blocksim.run.solvers import ADAPTIVE, FIXED_STEP, SOLVERS

#: Default number of logged samples when no log interval is given.
DEFAULT_SAMPLES = 10_000
#: Most steps a run may take: fixed steps of ``dt``, or for an adaptive solver the horizon
#: over ``max_step`` (the fixed-step grid is built before the run, 8 bytes a step).
MAX_STEPS = 10**7
#: Most samples a run may log (each holds every logged signal and state in memory).
MAX_SAMPLES = 10**6
#: Smallest step, log interval or horizon relative to the largest time of the run: below
#: it ``t + dt`` is hardly distinguishable from ``t`` in floating point.
TIME_RESOLUTION = 1e-12
#: Default evaluation budget of an adaptive run (``max_rhs``): right-hand-side evaluations,
#: a tenth of :data:`MAX_STEPS`. An adaptive solver whose step keeps shrinking (a fast
#: oscillation, a stiff mode) otherwise never finishes. 10^6 evaluations take about 20 s on
#: the plain path of a small diagram (about 20 µs each with scipy's solver) and 6 times what
#: the AHV main job's 300 s run needs (160,000).
MAX_RHS = MAX_STEPS // 10
#: The largest budget ``max_rhs`` may be set to (100 times :data:`MAX_STEPS`).
MAX_RHS_LIMIT = 100 * MAX_STEPS


class SettingError(DiagramError):
    """A run setting that cannot be honoured; ``setting`` is its name (a field of
    :class:`RunSettings`, e.g. ``"dt"``)."""

    def __init__(self, setting: str, message: str):
        super().__init__(message)
        self.setting = setting


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_))



@dataclass(frozen=True)
class RunSettings:
    """How to run: solver, step or tolerances, horizon, extra breakpoints, log interval.

    Attributes:
        solver: ``"rk4"`` or ``"euler"`` (fixed step ``dt``) or one of scipy's ``"RK45"``,
            ``"RK23"``, ``"DOP853"``, ``"Radau"``, ``"BDF"``, ``"LSODA"`` (``rtol``/``atol``,
            ``max_step``).
        t_start, t_end: the horizon (``t_end`` may be ``None`` in a file that leaves it to
            the caller).
        log_dt: interval of logged samples; ``None``: about :data:`DEFAULT_SAMPLES` over the
            horizon (a multiple of ``dt`` for fixed step).
        breakpoints: extra times at which integration restarts (blocks add their own).
        max_rhs: adaptive solvers only: the most right-hand-side evaluations the run may
            make (default :data:`MAX_RHS`); past it the run stops as failed, its samples
            kept, with a message naming the solver, the time reached and the step size.
    """

    solver: str = "rk4"
    t_start: float = 0.0
    t_end: float | None = None
    dt: float = 1e-3
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float = math.inf
    log_dt: float | None = None
    breakpoints: tuple[float, ...] = field(default_factory=tuple)
    #: Zero-crossing events: the time tolerance of their location, and the chattering
    #: limit (more than ``max_chatter`` events within ``chatter_window`` s stops the run).
    event_tol: float = 1e-10
    max_chatter: int = 100
    chatter_window: float = 1e-6
    max_rhs: int = MAX_RHS

    def __post_init__(self) -> None:
        object.__setattr__(self, "breakpoints", tuple(float(b) for b in self.breakpoints))

    @property
    def fixed_step(self) -> bool:
        """Whether the solver takes steps of ``dt``."""
        return self.solver in FIXED_STEP

    def replace(self, **changes: Any) -> RunSettings:
        """A copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes)

    def check(self, *, horizon: bool = True) -> RunSettings:
        """Refuse settings a run cannot honour; returns ``self``.

        Every value must be a finite number (``max_step`` may be infinite), the steps and
        tolerances positive, the horizon long enough to hold a step and short enough that
        the run takes at most :data:`MAX_STEPS` steps and logs at most :data:`MAX_SAMPLES`
        samples. For fixed step, ``dt`` may not exceed the horizon or an explicit ``log_dt``
        (the steps would silently be cut to it). A :class:`SettingError` names the setting.
        ``horizon=False`` checks a file's table that leaves ``t_end`` to the caller: the
        horizon checks then run only when ``t_end`` is set.
        """
        if not isinstance(self.solver, str) or self.solver not in SOLVERS:
            raise SettingError("solver", f"unknown solver {self.solver!r}; choose one of "
                                         f"{', '.join(SOLVERS)}")
        for name in ("t_start", "t_end", "dt", "rtol", "atol", "max_step", "log_dt"):
            v = getattr(self, name)
            if v is None and name in ("t_end", "log_dt"):
                continue
            if not _is_number(v):
                raise SettingError(name, f"{name} must be a number, got {v!r}")
            if name != "max_step" and not math.isfinite(v):
                raise SettingError(name, f"{name} must be finite, got {v!r}")
            if name in ("dt", "rtol", "atol", "max_step", "log_dt") and not v > 0:
                raise SettingError(name, f"{name} must be positive, got {v!r}")
        for name in ("event_tol", "chatter_window"):
            v = getattr(self, name)
            if not _is_number(v) or not (math.isfinite(v) and v > 0):
                raise SettingError(name, f"{name} must be a finite positive number, got {v!r}")
        if not (_is_number(self.max_chatter) and float(self.max_chatter).is_integer()
                and self.max_chatter >= 1):
            raise SettingError("max_chatter", f"max_chatter must be a whole number >= 1, got "
                                              f"{self.max_chatter!r}")
        for b in self.breakpoints:
            if not math.isfinite(b):
                raise SettingError("breakpoints", f"breakpoints must be finite, got {b!r}")
        self._check_budget()
        if self.t_end is None:
            if horizon:
                raise SettingError("t_end", "no horizon: t_end is not set")
            return self
        self._check_horizon()
        return self

    def _check_horizon(self) -> None:
        t0, t1 = float(self.t_start), float(self.t_end)
        if not t1 > t0:
            raise SettingError("t_end", f"t_end ({t1!r}) must be greater than t_start ({t0!r})")
        span = t1 - t0
        if not math.isfinite(span):
            raise SettingError("t_end", f"the horizon t_end - t_start = {t1!r} - {t0!r} is not "
                                        "a finite number of seconds")
        res = TIME_RESOLUTION * max(abs(t0), abs(t1))
        if not span > res:
            raise SettingError("t_end", f"the horizon {span!r} s is below the time resolution "
                                        f"at t = {max(abs(t0), abs(t1))!r} s (relative "
                                        f"{TIME_RESOLUTION:g})")
        if self.fixed_step:
            self._check_step("dt", self.dt, span, res)
            if self.dt > span * (1 + 1e-9):
                raise SettingError("dt", f"dt ({self.dt!r}) is longer than the horizon "
                                         f"({span!r} s): the run could not take one step of dt; "
                                         "choose a smaller dt or a longer horizon")
            if self.log_dt is not None and self.log_dt < self.dt * (1 - 1e-9):
                raise SettingError("dt", f"dt ({self.dt!r}) is longer than the log interval "
                                         f"log_dt ({self.log_dt!r}): every logged sample would "
                                         "cut the steps to log_dt; choose dt <= log_dt "
                                         "(log_dt a multiple of dt)")
        elif math.isfinite(self.max_step):
            self._check_step("max_step", self.max_step, span, res)
        log_dt = self.log_interval()
        if span / log_dt > MAX_SAMPLES:
            raise SettingError("log_dt", f"log_dt ({log_dt!r}) over the horizon ({span!r} s) "
                                         f"logs {span / log_dt:.3g} samples, more than the "
                                         f"limit of {MAX_SAMPLES:.0e} (MAX_SAMPLES); choose a "
                                         "larger log_dt or a shorter horizon")
        if log_dt < res:
            raise SettingError("log_dt", f"log_dt ({log_dt!r}) is below the time resolution at "
                                         f"t = {max(abs(t0), abs(t1))!r} s")

    def _check_budget(self) -> None:
        v = self.max_rhs
        if not (_is_number(v) and math.isfinite(v) and float(v).is_integer()):
            raise SettingError("max_rhs", f"max_rhs must be a whole number of evaluations, "
                                          f"got {v!r}")
        if not 1 <= v <= MAX_RHS_LIMIT:
            raise SettingError("max_rhs", f"max_rhs must be between 1 and {MAX_RHS_LIMIT:.0e} "
                                          f"(MAX_RHS_LIMIT) evaluations, got {v!r}")

    @staticmethod
    def _check_step(name: str, step: float, span: float, res: float) -> None:
        if span / step > MAX_STEPS:
            what = "steps" if name == "dt" else "steps at least"
            raise SettingError(name, f"{name} ({step!r}) over the horizon ({span!r} s) means "
                                     f"{span / step:.3g} {what}, more than the limit of "
                                     f"{MAX_STEPS:.0e} (MAX_STEPS); choose a larger {name} "
                                     "or a shorter horizon")
        if step < res:
            raise SettingError(name, f"{name} ({step!r}) is below the time resolution of "
                                     f"the horizon's times ({res!r} s)")

    def step_floor(self) -> float:
        """The smallest step an adaptive run may take: :data:`TIME_RESOLUTION` times the
        largest time of the run. Needs ``t_end``."""
        return TIME_RESOLUTION * max(abs(float(self.t_start)), abs(float(self.t_end)))

    def log_interval(self) -> float:
        """The log interval a run uses: ``log_dt``, or by default about
        :data:`DEFAULT_SAMPLES` samples over the horizon (a multiple of ``dt`` for fixed
        step). Needs ``t_end``."""
        return log_interval(float(self.t_start), float(self.t_end), self.solver, self.dt,
                            self.log_dt)

    def simulate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`blocksim.simulate` (everything but ``t_end``)."""
        kw: dict[str, Any] = {"solver": self.solver, "t_start": self.t_start,
                              "breakpoints": list(self.breakpoints), "log_dt": self.log_dt}
        if self.fixed_step:
            kw["dt"] = self.dt
        else:
            kw.update(rtol=self.rtol, atol=self.atol, max_step=self.max_step)
            if self.max_rhs != MAX_RHS:
                kw["max_rhs"] = int(self.max_rhs)
        return kw

    def describe(self) -> str:
        """``rk4, dt = 0.001`` or ``RK45, rtol = 1e-06, atol = 1e-08``."""
        if self.fixed_step:
            return f"{self.solver}, dt = {self.dt:g}"
        return f"{self.solver}, rtol = {self.rtol:g}, atol = {self.atol:g}"

    def meta(self, bps: Sequence[float], log_dt: float) -> dict[str, Any]:
        """The settings part of a result's ``meta``."""
        return {"solver": self.solver, "t_start": self.t_start, "t_end": self.t_end,
                "breakpoints": list(bps), "log_dt": log_dt,
                **({"dt": self.dt} if self.fixed_step
                   else {"rtol": self.rtol, "atol": self.atol})}

    def times(self, block_breakpoints: Iterable[float], rates: Sequence[Any] = ()) -> RunTimes:
        """The run's time points, with the blocks' breakpoints added to :attr:`breakpoints`
        and the sample hits of ``rates`` (:mod:`blocksim.run.hits`; a rate with more hits
        than :data:`MAX_STEPS` is refused, naming its blocks)."""
        t0, t1 = float(self.t_start), float(self.t_end)
        bps = sorted({b for b in [*block_breakpoints, *self.breakpoints] if t0 < b < t1})
        log_dt, t_log = sampling(t0, t1, self.solver, self.dt, self.log_dt)
        hits, due = hit_schedule(rates, t0, t1)
        if len(hits):
            t_log = snap_to_hits(t_log, hits, hit_tolerance(rates))
        return RunTimes(t0, t1, tuple(bps), log_dt, t_log, hits, due)


def log_interval(t0: float, t1: float, solver: str, dt: float, log_dt: float | None) -> float:
    """``log_dt``, or the default: about :data:`DEFAULT_SAMPLES` samples over ``[t0, t1]``
    (a multiple of ``dt`` for fixed step)."""
    if log_dt is not None:
        return log_dt
    log_dt = (t1 - t0) / DEFAULT_SAMPLES
    if solver in FIXED_STEP:
        log_dt = max(dt, dt * round(log_dt / dt))
    return log_dt


def sampling(t0: float, t1: float, solver: str, dt: float,
             log_dt: float | None) -> tuple[float, np.ndarray]:
    """The log interval (default: about :data:`DEFAULT_SAMPLES` samples, a multiple of ``dt``
    for fixed step) and the log times over ``[t0, t1]``."""
    span = t1 - t0
    log_dt = log_interval(t0, t1, solver, dt, log_dt)
    if not log_dt > 0:
        raise DiagramError(f"log_dt must be positive, got {log_dt}")
    n_log = int(math.floor(span / log_dt + 1e-9))
    t_log = np.append(t0 + log_dt * np.arange(n_log + 1), t1)
    return log_dt, np.unique(np.minimum(t_log, t1))


@dataclass(frozen=True)
class RunTimes:
    """The time points of one run: horizon, breakpoints, log interval and log times."""

    t0: float
    t1: float
    breakpoints: tuple[float, ...]
    log_dt: float
    t_log: np.ndarray
    #: sample hit times and their due flags (:func:`blocksim.run.hits.hit_schedule`)
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0))
    due: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))

    @property
    def pieces(self) -> list[tuple[float, float]]:
        """The intervals between breakpoints and sample hits (integration restarts at
        each)."""
        inner = self.hits[(self.hits > self.t0) & (self.hits < self.t1)].tolist()
        edges = [self.t0, *sorted({*self.breakpoints, *inner}), self.t1] if inner else [
            self.t0, *self.breakpoints, self.t1]
        return list(zip(edges[:-1], edges[1:], strict=True))

    def fixed_grid(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The fixed-step grid (steps of ``dt`` plus breakpoints and log times), the mask of
        the steps whose start is logged, and each step's last evaluation time: its end, or
        just before it when the end is a breakpoint (the next piece sees the switch)."""
        grid = time_grid(self.t0, self.t1, dt, np.concatenate(
            [np.asarray(self.breakpoints, dtype=np.float64), self.t_log, self.hits]))
        # Each log time is a grid point up to round-off (time_grid merged it with its
        # neighbour: 0.05*3 and 0.001*150 differ in the last bit), so mark the nearest
        # grid point rather than testing exact membership, which dropped samples.
        t_log = self.t_log
        pos = np.clip(np.searchsorted(grid, t_log), 1, len(grid) - 1)
        near = np.where(t_log - grid[pos - 1] <= grid[pos] - t_log, pos - 1, pos)
        log_mask = np.zeros(len(grid) - 1, dtype=bool)
        log_mask[near[near < len(grid) - 1]] = True
        t_hi_of = grid[1:].copy()
        if self.breakpoints:  # vectorised: a Python loop over a 300 000-step grid took 0.2 s
            at = np.flatnonzero(np.isin(t_hi_of, np.asarray(self.breakpoints, dtype=float)))
            t_hi_of[at] = np.nextafter(t_hi_of[at], -np.inf)
        return grid, log_mask, t_hi_of


def time_grid(t0: float, t1: float, dt: float, extra: list[float] | np.ndarray) -> np.ndarray:
    """Regular grid of step ``dt`` from ``t0`` to ``t1`` plus the ``extra`` times, sorted,
    with points closer than ``1e-9 dt`` to the one before merged into it (round-off
    duplicates) and the last point exactly ``t1``.

    The extra times (log times, breakpoints, hits: thousands) are merged into the regular grid
    (hundreds of thousands of points) where they fall, rather than the whole grid sorted again.
    """
    n = int(math.floor((t1 - t0) / dt + 1e-9))
    grid = t0 + dt * np.arange(n + 1)
    pts = np.asarray(extra, dtype=np.float64).ravel()
    pts = np.sort(pts[(pts > t0) & (pts < t1)])
    grid = np.insert(grid, np.searchsorted(grid, pts), pts)
    grid = np.append(grid, t1)
    if grid.size > 1 and grid[-2] > t1:  # n dt past t1 by round-off
        grid.sort()
    keep = np.empty(grid.size, dtype=bool)
    keep[0] = True
    np.greater(np.diff(grid), 1e-9 * dt, out=keep[1:])
    grid = grid[keep]
    grid[-1] = t1
    return grid


def settings_from(values: Mapping[str, Any]) -> RunSettings:
    """:class:`RunSettings` from keyword values (unknown names refused, naming them)."""
    names = {f.name for f in dataclasses.fields(RunSettings)}
    bad = [k for k in values if k not in names]
    if bad:
        raise DiagramError(f"unknown run setting {bad[0]!r}; the settings are "
                           f"{', '.join(sorted(names))}")
    return RunSettings(**values)


#: The names of the settings (the fields of :class:`RunSettings`).
SETTING_NAMES = tuple(f.name for f in dataclasses.fields(RunSettings))
#: The keys of a file's ``[solver]`` table: the setting names, with ``solver`` written
#: ``method`` (``[solver] method = "RK45"``).
FILE_KEYS = tuple("method" if n == "solver" else n for n in SETTING_NAMES)


def from_file_keys(table: Mapping[str, Any]) -> RunSettings:
    """:class:`RunSettings` from already checked ``[solver]`` values (file key names)."""
    return settings_from({("solver" if k == "method" else k): v for k, v in table.items()})


def file_table(settings: RunSettings) -> dict[str, Any]:
    """The settings as ``[solver]`` values (file key names), every field."""
    return {("method" if f.name == "solver" else f.name): (
        list(getattr(settings, f.name)) if f.name == "breakpoints" else getattr(settings, f.name))
        for f in dataclasses.fields(settings)}

__all__ = ["ADAPTIVE", "DEFAULT_SAMPLES", "FILE_KEYS", "FIXED_STEP", "MAX_RHS", "MAX_RHS_LIMIT",
           "MAX_SAMPLES", "MAX_STEPS",
           "SETTING_NAMES", "SOLVERS", "TIME_RESOLUTION", "RunSettings", "RunTimes",
           "SettingError", "file_table", "from_file_keys", "log_interval", "sampling",
           "settings_from", "time_grid"]
