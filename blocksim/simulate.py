"""Running a diagram: ``simulate(diagram_or_model, t_end, ...)`` -> :class:`SimulationResult`."""

from __future__ import annotations

import math
import os
import time as _time
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

import numpy as np

from .compile import CompiledModel
from .diagram import Diagram
from .errors import DiagramError, FastPathError, FastPathWarning, SimulationError
from .results import SimulationResult
from .solvers import (
    ADAPTIVE,
    FIXED_STEP,
    SOLVERS,
    KernelFault,
    NonFinite,
    Progress,
    SolverFailure,
    Trajectory,
    integrate_adaptive,
    integrate_fixed,
    time_grid,
)

#: Default number of logged samples when no log interval is given.
DEFAULT_SAMPLES = 10_000

FastMode = bool | str  # True, False or "auto"
_FAST_DEFAULT: ContextVar[FastMode | None] = ContextVar("blocksim_fast_default", default=None)
_FAST_WORDS = {"auto": "auto", "1": True, "true": True, "yes": True, "on": True,
               "0": False, "false": False, "no": False, "off": False}


def parse_fast(value: Any) -> FastMode:
    """``True``, ``False`` or ``"auto"`` from a bool or a word (``"auto"``, ``"1"``, ``"off"``)."""
    if isinstance(value, bool):
        return value
    word = _FAST_WORDS.get(str(value).strip().lower())
    if word is None:
        raise DiagramError(f"fast must be True, False or 'auto', got {value!r}")
    return word


def default_fast() -> FastMode:
    """What ``simulate(fast=None)`` means: the innermost :func:`fast_default`, else the
    ``BLOCKSIM_FAST`` environment variable, else ``"auto"``."""
    mode = _FAST_DEFAULT.get()
    if mode is None:
        mode = parse_fast(os.environ.get("BLOCKSIM_FAST", "auto"))
    return mode


@contextmanager
def fast_default(mode: Any) -> Iterator[None]:
    """Within the ``with`` block, ``simulate(fast=None)`` means ``mode`` (the CLI's
    ``--fast/--no-fast`` reach the runs a scenario runner makes this way)."""
    token = _FAST_DEFAULT.set(parse_fast(mode))
    try:
        yield
    finally:
        _FAST_DEFAULT.reset(token)


def choose_path(model: CompiledModel, fast: Any, solver: str) -> tuple[Any, dict[str, Any]]:
    """The compiled plan to run (or ``None`` for the plain path) and the words saying why.

    ``fast``: ``True`` requires the fast path (:class:`~blocksim.errors.FastPathError` with
    the reason if impossible), ``False`` runs the plain path, ``"auto"`` the fast path when
    numba is installed and every block compiles (with a :class:`FastPathWarning` naming the
    blocks that held it back otherwise), ``None`` the process default (:func:`default_fast`).
    """
    from .fast import numba_available

    mode = default_fast() if fast is None else parse_fast(fast)
    if mode is False:
        return None, {"used": False, "reason": "disabled (fast=False)"}
    if not numba_available():
        why = "numba is not installed (pip install 'blocksim[fast]')"
        if mode is True:
            raise FastPathError(f"{model.name}: the fast path was required but {why}")
        return None, {"used": False, "reason": why}
    try:
        plan = model.fast_plan()
        if solver in FIXED_STEP:
            plan.prepare_loop()
        elif solver == "RK45":
            plan.prepare_rk45()  # compiled RK45 loop: compile now, not inside the run's time
        else:
            plan.prepare_finite()  # scipy's solvers on the compiled right-hand side
    except FastPathError as err:
        if mode is True:
            raise
        warnings.warn(f"{err}; running on the plain path", FastPathWarning, stacklevel=3)
        return None, {"used": False, "reason": str(err), "blocks": err.blocks}
    return plan, dict(plan.info)


def simulate(
    system: Diagram | CompiledModel,
    t_end: float,
    *,
    t_start: float = 0.0,
    solver: str = "rk4",
    dt: float = 1e-3,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_step: float = math.inf,
    log_dt: float | None = None,
    log: Iterable[str] | None = None,
    x0: Mapping[str, Sequence[float]] | np.ndarray | None = None,
    params: Mapping[str, Any] | None = None,
    inputs: Mapping[str, Any] | None = None,
    breakpoints: Iterable[float] = (),
    progress: Progress | None = None,
    fast: FastMode | None = None,
) -> SimulationResult:
    """Simulate ``system`` from ``t_start`` to ``t_end``.

    Args:
        solver: ``"rk4"`` or ``"euler"`` (fixed step ``dt``) or one of scipy's ``"RK45"``,
            ``"RK23"``, ``"DOP853"``, ``"Radau"``, ``"BDF"``, ``"LSODA"`` (``rtol``/``atol``).
        log_dt: interval of logged samples (a multiple of ``dt`` for fixed step). Default:
            about :data:`DEFAULT_SAMPLES` samples over the horizon.
        log: signals to log (``"block.port"``); default all.
        x0: initial state, per block ``{"plant": [...]}`` or a full vector.
        params: parameter values ``{"block.param": value}`` for this run only.
        inputs: constant values of top-level exposed inputs for this run.
        breakpoints: extra times at which integration restarts (block breakpoints are added).
        progress: called now and then with the current time.
        fast: ``"auto"`` runs the compiled fast path (:mod:`blocksim.fast`) when numba is
            installed and every block compiles, else the plain path; ``True`` requires it;
            ``False`` runs the plain path; ``None`` (default) means :func:`default_fast`
            (``$BLOCKSIM_FAST``, else ``"auto"``). Both paths give the same numbers to
            round-off. ``result.meta["fast_path"]`` says which ran, and why not the fast one.
            The compiled plan is built once per model and cached on disk between runs; its
            compile time is not part of ``meta["wall_time"]``.

    Raises:
        SimulationError: on a non-finite value or a solver failure; ``err.result`` holds the
            samples computed up to that point.
        FastPathError: ``fast=True`` and the fast path cannot run this model.
    """
    model = system.build() if isinstance(system, Diagram) else system
    check_settings(solver, t_start, t_end, dt)
    saved_p = model.P.copy()
    try:
        for k, v in (params or {}).items():
            model.set_param(k, v)
        for k, v in (inputs or {}).items():
            model.set_input(k, v)
        if isinstance(x0, np.ndarray):
            X0 = np.asarray(x0, dtype=float).reshape(-1).copy()
            if X0.size != model.n_states:
                raise DiagramError(f"x0 has {X0.size} elements, the model has {model.n_states}")
        else:
            X0 = model.initial_state(x0)
        model.refresh_params()
        plan, fast_meta = choose_path(model, fast, solver)
        return _run(model, float(t_start), float(t_end), solver, dt, rtol, atol, max_step,
                    log_dt, log, X0, list(breakpoints), progress, plan, fast_meta)
    finally:
        model.P[:] = saved_p
        model.refresh_params()


def check_settings(solver: str, t_start: float, t_end: float, dt: float) -> None:
    """Refuse an unknown solver, an empty horizon or a non-positive fixed step."""
    if solver not in SOLVERS:
        raise DiagramError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    if not t_end > t_start:
        raise DiagramError(f"t_end ({t_end}) must be greater than t_start ({t_start})")
    if solver in FIXED_STEP and not dt > 0:
        raise DiagramError(f"dt must be positive, got {dt}")


def sampling(t0: float, t1: float, solver: str, dt: float,
             log_dt: float | None) -> tuple[float, np.ndarray]:
    """The log interval (default: about :data:`DEFAULT_SAMPLES` samples, a multiple of ``dt``
    for fixed step) and the log times over ``[t0, t1]``."""
    span = t1 - t0
    if log_dt is None:
        log_dt = span / DEFAULT_SAMPLES
        if solver in FIXED_STEP:
            log_dt = max(dt, dt * round(log_dt / dt))
    if not log_dt > 0:
        raise DiagramError(f"log_dt must be positive, got {log_dt}")
    n_log = int(math.floor(span / log_dt + 1e-9))
    t_log = np.append(t0 + log_dt * np.arange(n_log + 1), t1)
    return log_dt, np.unique(np.minimum(t_log, t1))


def fixed_grid(t0: float, t1: float, dt: float, bps: Sequence[float],
               t_log: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fixed-step grid (steps of ``dt`` plus breakpoints and log times) and the mask of
    the steps whose start is logged."""
    grid = time_grid(t0, t1, dt, [*bps, *t_log.tolist()])
    # Each log time is a grid point up to round-off (time_grid merged it with its
    # neighbour: 0.05*3 and 0.001*150 differ in the last bit), so mark the nearest
    # grid point rather than testing exact membership, which dropped samples.
    pos = np.clip(np.searchsorted(grid, t_log), 1, len(grid) - 1)
    near = np.where(t_log - grid[pos - 1] <= grid[pos] - t_log, pos - 1, pos)
    log_mask = np.zeros(len(grid) - 1, dtype=bool)
    log_mask[near[near < len(grid) - 1]] = True
    return grid, log_mask


def base_meta(model: CompiledModel, t0: float, t1: float, solver: str, dt: float, rtol: float,
              atol: float, bps: Sequence[float], log_dt: float,
              fast_meta: dict[str, Any] | None) -> dict[str, Any]:
    """The settings part of a result's ``meta`` (the outcome is added after the run)."""
    return {
        "diagram": model.name, "source": model.source, "solver": solver, "t_start": t0,
        "t_end": t1, "breakpoints": list(bps), "log_dt": log_dt,
        **({"dt": dt} if solver in FIXED_STEP else {"rtol": rtol, "atol": atol}),
        "fast_path": fast_meta or {"used": False, "reason": "disabled (fast=False)"},
    }


def _run(model: CompiledModel, t0: float, t1: float, solver: str, dt: float, rtol: float,
         atol: float, max_step: float, log_dt: float | None, log: Iterable[str] | None,
         X0: np.ndarray, extra_bps: list[float], progress: Progress | None, plan: Any = None,
         fast_meta: dict[str, Any] | None = None) -> SimulationResult:
    bps = sorted({b for b in [*model.breakpoints(), *extra_bps] if t0 < b < t1})
    keep, signals = _log_layout(model, log)
    log_dt, t_log = sampling(t0, t1, solver, dt, log_dt)
    meta = base_meta(model, t0, t1, solver, dt, rtol, atol, bps, log_dt, fast_meta)
    wall0 = _time.perf_counter()
    traj = Trajectory()
    error: SimulationError | None = None
    try:
        if solver in FIXED_STEP:
            grid, log_mask = fixed_grid(t0, t1, dt, bps, t_log)
            if plan is not None:
                plan.integrate_fixed(X0, grid, log_mask, set(bps), solver, keep, progress, traj)
            else:
                integrate_fixed(model.rhs_into, model.outputs, X0, grid, log_mask, set(bps),
                                solver, keep, progress, traj)
        else:
            edges = [t0, *bps, t1]
            pieces = list(zip(edges[:-1], edges[1:], strict=True))
            # traj is passed in so that a failure keeps the samples computed before it.
            if plan is not None and solver == "RK45" and plan.rk45_applies(rtol, atol,
                                                                           max_step):
                plan.integrate_rk45(X0, pieces, t_log, rtol, atol, max_step, keep, progress,
                                    traj)
            elif plan is not None:
                integrate_adaptive(plan.rhs_checked, plan.outputs, X0, pieces, t_log, solver,
                                   rtol, atol, max_step, keep, progress, traj,
                                   rhs_checks_finite=True)
            else:
                integrate_adaptive(model.rhs, model.outputs, X0, pieces, t_log, solver, rtol,
                                   atol, max_step, keep, progress, traj)
    except NonFinite as e:
        where = (model.diagnose(e.t, e.x_good)
                 or (model.diagnose(e.t, e.x_bad) if e.x_bad is not None else None)
                 or model.diagnose(e.t_good, e.x_good))
        blk, port, detail = where if where else ("?", "?", "")
        detail = f" ({detail})" if detail else ""
        msg = (f"{model.source + ': ' if model.source else ''}non-finite value (NaN or Inf) in "
               f"block '{blk}', {port}, at t = {e.t:.6g} s{detail}; the result up to "
               f"t = {traj.t[-1] if traj.t else t0:.6g} s is kept in err.result")
        error = SimulationError(msg, time=e.t, block=blk, port=port)
    except KernelFault as e:
        found, t_fail = None, e.t
        for tc, xc in e.candidates:
            found = model.locate_fault(tc, xc)
            if found:
                t_fail = tc
                break
        if found:
            blk, kind, exc = found
            what = (f"block '{blk}' failed in {kind}() at t = {t_fail:.6g} s: "
                    f"{type(exc).__name__}: {exc}")
        else:
            blk, kind = "?", "?"
            what = f"a block function failed at t = {e.t:.6g} s: {e}"
        msg = (f"{model.source + ': ' if model.source else ''}{what}; the result up to "
               f"t = {traj.t[-1] if traj.t else t0:.6g} s is kept in err.result")
        error = SimulationError(msg, time=t_fail, block=blk, port=kind)
    except SolverFailure as e:
        error = SimulationError(f"{model.source + ': ' if model.source else ''}{e}", time=e.t)
    wall = _time.perf_counter() - wall0
    meta.update(wall_time=wall, n_rhs=traj.n_rhs, n_steps=traj.n_steps,
                status="ok" if error is None else "failed")
    if error is not None:
        meta["error"] = str(error)
    ny = len(keep) if keep is not None else model.n_outputs
    result = SimulationResult(
        np.array(traj.t), np.array(traj.Y).reshape(len(traj.t), ny),
        np.array(traj.X).reshape(len(traj.t), model.n_states), signals,
        {k: (v.start, v.stop) for k, v in model.state_slices.items()}, model.state_names, meta)
    if error is not None:
        error.result = result
        raise error
    if progress is not None:
        progress(t1)  # the last word: a bar shown at all ends at 100 %
    return result


def _log_layout(model: CompiledModel, log: Iterable[str] | None):
    """Which Y elements to keep, and each logged signal's columns in the kept array."""
    if log is None:
        return None, {k: (v.index, v.shape, v.unit) for k, v in model.signals.items()}
    infos = {name: model.signal(name) for name in log}
    idx = np.unique(np.concatenate([v.index for v in infos.values()])) if infos else np.zeros(
        0, dtype=np.intp)
    pos = {int(j): k for k, j in enumerate(idx)}
    signals = {name: (np.array([pos[int(j)] for j in v.index]), v.shape, v.unit)
               for name, v in infos.items()}
    return idx, signals


__all__ = ["simulate", "choose_path", "default_fast", "fast_default", "parse_fast", "ADAPTIVE",
           "FIXED_STEP", "SOLVERS"]
