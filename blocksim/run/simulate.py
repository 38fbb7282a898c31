"""Running a diagram: ``simulate(diagram_or_model, t_end, ...)`` -> :class:`SimulationResult`.

A run is a model, a :class:`~blocksim.run.context.RunContext` (its values), and
:class:`~blocksim.run.settings.RunSettings` (how to integrate and log). :func:`run_context`
binds the chosen backend to the context, integrates, and turns a failure into a
:class:`~blocksim.errors.SimulationError` that keeps the samples computed before it.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.analysis.jacobian import solver_jacobian
from blocksim.errors import SimulationError
from blocksim.model.diagram import Diagram
from blocksim.run.context import RunContext
from blocksim.run.diagnosis import RUN_FAILURES, explain_failure
from blocksim.run.events import Chattering, chattering_error, run_with_events
from blocksim.run.fastpolicy import Probe, plain_probe
from blocksim.run.paths import FastMode, choose_path
from blocksim.run.results import SimulationResult
from blocksim.run.settings import DEFAULT_SAMPLES, MAX_RHS, RunSettings, RunTimes
from blocksim.run.solvers import Progress, Trajectory, integrate_adaptive, integrate_fixed

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel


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
    max_rhs: int = MAX_RHS,
    log_dt: float | None = None,
    log: Iterable[str] | None = None,
    x0: Mapping[str, Sequence[float]] | Sequence[float] | np.ndarray | None = None,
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
        max_rhs: adaptive solvers: the most right-hand-side evaluations of the run
            (default :data:`~blocksim.run.settings.MAX_RHS`); past it the run fails with the
            solver, the time reached and the step size named.
        progress: called now and then with the current time.
        fast: ``"auto"`` runs the compiled fast path (:mod:`blocksim.backends.numba`) when numba is
            installed and every block compiles, else the plain path; when its compiled module
            is not cached yet, a short run runs plain instead of waiting for the compile
            (:mod:`blocksim.run.fastpolicy`: a plain probe, restarted compiled when that is
            shorter); ``True`` requires it (and compiles);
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
    settings = RunSettings(solver, t_start, t_end, dt, rtol, atol, max_step, log_dt,
                           tuple(breakpoints), max_rhs=max_rhs).check()
    ctx = model.context(params, inputs, x0)
    # "auto" with the compiled module not cached: plain, unless compiling is shorter
    # (blocksim.run.fastpolicy); a stopped probe's partial result is dropped.
    probe = plain_probe(model, fast, settings)
    if probe is not None and probe.verdict is None:
        result = probe.run(model, lambda: run_context(model, ctx, settings, log, progress,
                                                      None, probe.meta, probe))
        if result is not None:
            return result
        ctx = model.context(params, inputs, x0)
    plan, fast_meta = choose_path(model, fast, solver)
    if probe is not None:
        fast_meta = probe.compiled(fast_meta)
    return run_context(model, ctx, settings, log, progress, plan, fast_meta)


def run_context(model: CompiledModel, ctx: RunContext, settings: RunSettings,
                log: Iterable[str] | None = None, progress: Progress | None = None,
                plan: Any = None, fast_meta: dict[str, Any] | None = None,
                probe: Probe | None = None) -> SimulationResult:
    """One run of ``model`` with the values ``ctx`` and the (checked) ``settings``, on the
    compiled ``plan`` (a :class:`~blocksim.backends.numba.plan.FastPlan`) or, when it is
    ``None``, on the plain path (watched by ``probe``, which may stop it with
    :class:`~blocksim.run.fastpolicy.ProbeStop`)."""
    P, X0 = ctx.P, np.array(ctx.x0)
    times = settings.times(model.breakpoints(P), model.plan.rates)
    keep, signals = log_layout(model, log)
    meta = base_meta(model, settings, times, fast_meta)
    wall0 = _time.perf_counter()
    traj = Trajectory()
    error: SimulationError | None = None
    try:
        fns = plan.bind(P) if plan is not None else model.bind(P)
        if probe is not None:
            fns = probe.wrap(fns)
        hit = fns.hit if model.plan.hybrid else None
        if model.plan.n_guards:
            run_with_events(model.plan, fns, P, X0, times, settings, keep, traj, hit)
        elif settings.fixed_step:
            if plan is not None:
                fns.integrate_fixed(X0, times, settings, keep, progress, traj)
            else:
                integrate_fixed(fns.rhs_into, fns.outputs, X0, times, settings, keep, progress,
                                traj, hit)
        # traj is passed in so that a failure keeps the samples computed before it.
        elif plan is not None and settings.solver == "RK45" and plan.rk45_applies(settings):
            fns.integrate_rk45(X0, times, settings, keep, progress, traj)
        elif plan is not None and settings.solver == "Radau" and plan.radau_applies(
                settings, jac := solver_jacobian(model.plan, P, "Radau")):
            meta["fast_path"]["loop"] = "radau"  # the compiled Radau, not scipy's
            fns.integrate_radau(X0, times, settings, keep, jac, progress, traj)
        elif plan is not None:
            integrate_adaptive(fns.rhs_checked, fns.outputs, X0, times, settings, keep,
                               progress, traj, rhs_checks_finite=True, hit=hit,
                               jac=solver_jacobian(model.plan, P, settings.solver),
                               continuous=model.plan.layout.continuous_index)
        else:
            integrate_adaptive(fns.rhs, fns.outputs, X0, times, settings, keep, progress,
                               traj, hit=hit, jac=solver_jacobian(model.plan, P,
                                                                   settings.solver),
                               continuous=model.plan.layout.continuous_index)
    except RUN_FAILURES as e:
        error = explain_failure(model, P, e, traj.t[-1] if traj.t else times.t0)
    except Chattering as e:
        error = chattering_error(model.source, e, traj.t[-1] if traj.t else times.t0)
    wall = _time.perf_counter() - wall0
    meta.update(wall_time=wall, n_rhs=traj.n_rhs, n_steps=traj.n_steps,
                status="ok" if error is None else "failed")
    if model.plan.n_guards:
        meta["events"] = len(traj.events)
    if error is not None:
        meta["error"] = str(error)
    ny = len(keep) if keep is not None else model.n_outputs
    result = SimulationResult(
        np.array(traj.t), np.array(traj.Y).reshape(len(traj.t), ny),
        np.array(traj.X).reshape(len(traj.t), model.n_states), signals,
        {k: (v.start, v.stop) for k, v in model.state_slices.items()}, model.state_names, meta,
        traj.events)
    if error is not None:
        error.result = result
        raise error
    if progress is not None:
        progress(times.t1)  # the last word: a bar shown at all ends at 100 %
    return result


def base_meta(model: CompiledModel, settings: RunSettings, times: RunTimes,
              fast_meta: dict[str, Any] | None) -> dict[str, Any]:
    """The settings part of a result's ``meta`` (the outcome is added after the run)."""
    return {
        "diagram": model.name, "source": model.source, "solver": settings.solver,
        "t_start": times.t0, "t_end": times.t1, "breakpoints": list(times.breakpoints),
        "log_dt": times.log_dt,
        **({"dt": settings.dt} if settings.fixed_step
           else {"rtol": settings.rtol, "atol": settings.atol}),
        "fast_path": fast_meta or {"used": False, "reason": "disabled (fast=False)"},
    }


def log_layout(model: CompiledModel, log: Iterable[str] | None):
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


__all__ = ["DEFAULT_SAMPLES", "base_meta", "log_layout", "run_context", "simulate"]
