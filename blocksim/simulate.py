"""Running a diagram: ``simulate(diagram_or_model, t_end, ...)`` -> :class:`SimulationResult`."""

from __future__ import annotations

import math
import time as _time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .compile import CompiledModel
from .diagram import Diagram
from .errors import DiagramError, SimulationError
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

    Raises:
        SimulationError: on a non-finite value or a solver failure; ``err.result`` holds the
            samples computed up to that point.
    """
    model = system.build() if isinstance(system, Diagram) else system
    if solver not in SOLVERS:
        raise DiagramError(f"unknown solver {solver!r}; choose one of {', '.join(SOLVERS)}")
    if not t_end > t_start:
        raise DiagramError(f"t_end ({t_end}) must be greater than t_start ({t_start})")
    if solver in FIXED_STEP and not dt > 0:
        raise DiagramError(f"dt must be positive, got {dt}")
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
        return _run(model, float(t_start), float(t_end), solver, dt, rtol, atol, max_step,
                    log_dt, log, X0, list(breakpoints), progress)
    finally:
        model.P[:] = saved_p
        model.refresh_params()


def _run(model: CompiledModel, t0: float, t1: float, solver: str, dt: float, rtol: float,
         atol: float, max_step: float, log_dt: float | None, log: Iterable[str] | None,
         X0: np.ndarray, extra_bps: list[float], progress: Progress | None) -> SimulationResult:
    bps = sorted({b for b in [*model.breakpoints(), *extra_bps] if t0 < b < t1})
    keep, signals = _log_layout(model, log)
    span = t1 - t0
    if log_dt is None:
        log_dt = span / DEFAULT_SAMPLES
        if solver in FIXED_STEP:
            log_dt = max(dt, dt * round(log_dt / dt))
    if not log_dt > 0:
        raise DiagramError(f"log_dt must be positive, got {log_dt}")
    n_log = int(math.floor(span / log_dt + 1e-9))
    t_log = np.append(t0 + log_dt * np.arange(n_log + 1), t1)
    t_log = np.unique(np.minimum(t_log, t1))
    meta: dict[str, Any] = {
        "diagram": model.name, "source": model.source, "solver": solver, "t_start": t0,
        "t_end": t1, "breakpoints": bps, "log_dt": log_dt,
        **({"dt": dt} if solver in FIXED_STEP else {"rtol": rtol, "atol": atol}),
    }
    wall0 = _time.perf_counter()
    traj = Trajectory()
    error: SimulationError | None = None
    try:
        if solver in FIXED_STEP:
            grid = time_grid(t0, t1, dt, [*bps, *t_log.tolist()])
            # Each log time is a grid point up to round-off (time_grid merged it with its
            # neighbour: 0.05*3 and 0.001*150 differ in the last bit), so mark the nearest
            # grid point rather than testing exact membership, which dropped samples.
            pos = np.clip(np.searchsorted(grid, t_log), 1, len(grid) - 1)
            near = np.where(t_log - grid[pos - 1] <= grid[pos] - t_log, pos - 1, pos)
            log_mask = np.zeros(len(grid) - 1, dtype=bool)
            log_mask[near[near < len(grid) - 1]] = True
            integrate_fixed(model.rhs_into, model.outputs, X0, grid, log_mask, set(bps), solver,
                            keep, progress, traj)
        else:
            edges = [t0, *bps, t1]
            pieces = list(zip(edges[:-1], edges[1:], strict=True))
            # traj is passed in so that a failure keeps the samples computed before it.
            integrate_adaptive(model.rhs, model.outputs, X0, pieces, t_log, solver, rtol, atol,
                               max_step, keep, progress, traj)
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


__all__ = ["simulate", "ADAPTIVE", "FIXED_STEP", "SOLVERS"]
