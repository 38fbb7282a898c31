"""``simulate_batch``: N variants of one model (parameters, initial states) in one call.

Two paths, chosen like :func:`blocksim.simulate`'s ``fast`` argument:

* the **batched plain path** (:class:`~.plan.BatchPlan`): every block evaluated once per RHS
  evaluation over all variants (numpy rows), one integration of the stacked state. With a
  fixed-step solver each variant's numbers are those of its single run (to round-off: numpy's
  ufuncs and the math module may differ in the last bit). An adaptive solver takes one step
  sequence for the whole batch (its error norm spans all variants), so a variant agrees with
  its single run to the solver's tolerance, not to round-off;
* the **compiled path** (:mod:`blocksim.backends.numba`): the variants run one after another
  through the model's compiled plan, built once; each variant's numbers are exactly those of
  its single run. Compiled, a variant's whole run is a few machine-code loops: batching saves
  the per-run set-up, while the arithmetic is already as cheap as it gets.

A variant that fails (NaN, a block raising, the solver giving up) never costs the others:
the batch is run again one variant at a time and the failure is recorded for that variant
alone, with the diagnosis a single run gives (block, port, time).
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from blocksim.backends.batch.plan import BatchPlan
from blocksim.compile import CompiledModel
from blocksim.errors import DiagramError, SimulationError
from blocksim.model.diagram import Diagram
from blocksim.run.context import RunContext, check_rate_param, input_param
from blocksim.run.paths import choose_path
from blocksim.run.results import SimulationResult
from blocksim.run.settings import MAX_RHS, RunSettings
from blocksim.run.simulate import base_meta, log_layout, run_context
from blocksim.run.solvers import (
    KernelFault,
    NonFinite,
    Progress,
    SolverFailure,
    Trajectory,
    integrate_adaptive,
    integrate_fixed,
)

#: Plain-path batches smaller than this run one by one (see ``simulate_batch(min_batch=)``):
#: on the Figure 1 loop the batched plan overtakes single runs at about 11 variants (a batch
#: of 16 costs 0.22 s per variant per simulated 2 s, a single run 0.31 s); 16 leaves a margin.
MIN_BATCH = 16
#: ``on_variant(j, result, error)``: variant ``j`` is done (``error`` is None if it ran).
OnVariant = Callable[[int, SimulationResult | None, SimulationError | None], None]
ParamsSpec = Mapping[str, Any] | Sequence[Mapping[str, Any]] | None
X0Spec = Mapping[str, Any] | np.ndarray | Sequence[Any] | None


class BatchResult:
    """The outcome of :func:`simulate_batch`: one :class:`SimulationResult` per variant.

    ``result[j]`` is variant ``j``'s result (raises its :class:`SimulationError` if it
    failed); ``result.errors[j]`` is ``None`` or that error (its ``.result`` holds the samples
    computed before the failure); ``result.ok`` is a boolean array; ``result.stack(name)``
    stacks a signal over the variants, shape (N, len(t), ...) (all variants must have run to
    the end). ``result.meta`` says which path ran, the wall time and, on the batched plain
    path, how each kernel was evaluated.
    """

    def __init__(self, results: list[SimulationResult | None],
                 errors: list[SimulationError | None], meta: dict[str, Any]):
        self.results = results
        self.errors = errors
        self.meta = meta

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, j: int) -> SimulationResult:
        err = self.errors[j]
        if err is not None:
            raise err
        res = self.results[j]
        assert res is not None
        return res

    @property
    def t(self) -> np.ndarray:
        """The time grid of the first variant that ran to the end (every variant logs at
        the same times unless a terminal event ended it early)."""
        for res, err in zip(self.results, self.errors, strict=True):
            if err is None and res is not None:
                return res.t
        raise SimulationError("no variant ran to the end")

    @property
    def ok(self) -> np.ndarray:
        """Which variants ran to the end."""
        return np.array([e is None for e in self.errors], dtype=bool)

    def stack(self, name: str) -> np.ndarray:
        """Signal ``name`` of every variant, shape (N, len(t), *shape)."""
        bad = [j for j, e in enumerate(self.errors) if e is not None]
        if bad:
            raise SimulationError(f"variants {bad[:10]} failed; stack the others by hand")
        return np.stack([self[j][name] for j in range(len(self))])


# -- the variants ---------------------------------------------------------------------------------
def _batch_size(n: int | None, params: ParamsSpec, x0: X0Spec, model: CompiledModel) -> int:
    sizes = set()
    if n is not None:
        sizes.add(int(n))
    if isinstance(params, Sequence) and not isinstance(params, (str, bytes)):
        sizes.add(len(params))
    if isinstance(x0, np.ndarray) and x0.ndim == 2:
        sizes.add(x0.shape[0])
    elif isinstance(x0, Sequence) and not isinstance(x0, (str, bytes, np.ndarray)):
        sizes.add(len(x0))
    if isinstance(params, Mapping):
        for name, v in params.items():
            if name not in model.param_slices:
                model.get_param(name)  # raises the DiagramError naming it, with suggestions
            shape = model.param_slices[name][1]
            a = np.asarray(v)
            if a.shape != tuple(shape) and a.ndim >= 1:
                sizes.add(a.shape[0])
    if len(sizes) > 1:
        raise DiagramError(f"batch: the batch sizes given disagree: {sorted(sizes)}")
    if not sizes:
        raise DiagramError("batch: give n, or parameters / initial states with a batch axis")
    size = sizes.pop()
    if size < 1:
        raise DiagramError(f"batch: the batch size must be at least 1, got {size}")
    return size


def variant_params(model: CompiledModel, n: int, params: ParamsSpec,
                   inputs: Mapping[str, Any] | None = None) -> np.ndarray:
    """The variants' parameter vectors, shape (n, n_params).

    ``params`` maps ``"block.param"`` to a value of the parameter's own shape (shared by all
    variants) or of shape (n, *shape) (one per variant); or it is a sequence of n such
    mappings, one per variant, of the parameter's own shape.
    """
    P = np.tile(model.P, (n, 1))

    def set_one(rows: slice | int, name: str, value: Any, per_variant: bool) -> None:
        if name not in model.param_slices:
            model.get_param(name)  # raises the DiagramError naming it, with suggestions
        check_rate_param(model.name, model.layout.rate_params, name)
        sl, shape = model.param_slices[name]
        size = sl.stop - sl.start
        a = np.asarray(value, dtype=float)
        if per_variant:
            if a.shape[:1] != (n,) or a[0].size != size:
                raise DiagramError(f"{model.name}: parameter {name!r} has shape {shape}; a "
                                   f"batch value needs shape ({n}, *{shape}), got {a.shape}")
            P[:, sl] = a.reshape(n, size)
        else:
            if a.size != size:
                raise DiagramError(f"{model.name}: parameter {name!r} has shape {shape}, got "
                                   f"{a.shape}")
            P[rows, sl] = a.reshape(size)

    for name, v in (inputs or {}).items():
        input_param(model.name, model.inputs, name)  # an unknown input raises, naming it
        set_one(slice(None), f"{name}.value", v, False)
    if isinstance(params, Mapping):
        for name, v in params.items():
            shape = model.param_slices[name][1] if name in model.param_slices else None
            a = np.asarray(v)
            set_one(slice(None), name, v, shape is not None and a.shape != tuple(shape))
    elif params is not None:
        for j, variant in enumerate(params):
            for name, v in variant.items():
                set_one(j, name, v, False)
    return P


def variant_states(model: CompiledModel, n: int, x0: X0Spec) -> np.ndarray:
    """The variants' initial states, shape (n, n_states).

    ``x0``: ``None`` (the model's), a full state vector (shared) or an (n, n_states) array, a
    mapping ``{"block": value}`` with values of the block's state size (shared) or (n, size),
    or a sequence of n per-variant vectors or mappings.
    """
    if x0 is None:
        return np.tile(model.x0, (n, 1))
    if isinstance(x0, np.ndarray):
        a = np.asarray(x0, dtype=float)
        if a.shape == (model.n_states,):
            return np.tile(a, (n, 1))
        if a.shape != (n, model.n_states):
            raise DiagramError(f"{model.name}: x0 has shape {a.shape}; the batch needs "
                               f"({model.n_states},) or ({n}, {model.n_states})")
        return a.copy()
    if isinstance(x0, Mapping):
        X = np.tile(model.x0, (n, 1))
        for blk, v in x0.items():
            model.initial_state({blk: np.zeros(_state_size(model, blk))})  # checks the name
            sl = model.state_slices[blk]
            a = np.asarray(v, dtype=float)
            k = sl.stop - sl.start
            if a.size == k:
                X[:, sl] = a.reshape(k)
            elif a.shape[:1] == (n,) and a[0].size == k:
                X[:, sl] = a.reshape(n, k)
            else:
                raise DiagramError(f"{model.name}: block {blk!r} has {k} states; its batch "
                                   f"initial state needs ({k},) or ({n}, {k}), got {a.shape}")
        return X
    rows = list(x0)
    return np.stack([model.initial_state(r) if isinstance(r, Mapping)
                     else _full_state(model, r) for r in rows])


def _state_size(model: CompiledModel, blk: str) -> int:
    sl = model.state_slices.get(blk)
    return 0 if sl is None else sl.stop - sl.start


def _full_state(model: CompiledModel, v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size != model.n_states:
        raise DiagramError(f"x0 has {a.size} elements, the model has {model.n_states}")
    return a


def batch_breakpoints(model: CompiledModel, P: np.ndarray) -> list[float]:
    """The union of every variant's block breakpoints, sorted."""
    out: set[float] = set()
    for li, b in enumerate(model.blocks):
        pb = P[:, model.leaf_p[li]]
        first = pb[0]
        rows = [first] if np.all(pb == first) else list(pb)
        for row in rows:
            out.update(float(v) for v in b.breakpoints(row))
    return sorted(v for v in out if math.isfinite(v))


# -- running -----------------------------------------------------------------------------------
def simulate_batch(
    system: Diagram | CompiledModel,
    t_end: float,
    *,
    n: int | None = None,
    params: ParamsSpec = None,
    x0: X0Spec = None,
    inputs: Mapping[str, Any] | None = None,
    t_start: float = 0.0,
    solver: str = "rk4",
    dt: float = 1e-3,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_step: float = math.inf,
    max_rhs: int = MAX_RHS,
    log_dt: float | None = None,
    log: Iterable[str] | None = None,
    breakpoints: Iterable[float] = (),
    progress: Progress | None = None,
    fast: Any = None,
    on_variant: OnVariant | None = None,
    min_batch: int = MIN_BATCH,
) -> BatchResult:
    """Simulate N variants of ``system`` at once; the arguments are :func:`blocksim.simulate`'s.

    Args:
        n: the batch size (else taken from ``params``/``x0``).
        params: ``{"block.param": value}`` with each value of the parameter's shape (shared)
            or (N, *shape) (one per variant), or a sequence of N per-variant mappings.
        x0: initial states: an (N, n_states) array, ``{"block": (N, size) array}``, a shared
            vector or mapping, or a sequence of N per-variant vectors or mappings.
        fast: ``False`` runs the batched plain path, ``True`` the compiled path, ``"auto"`` the
            compiled path when available (``None``: the process default, as for ``simulate``).
        progress: called now and then with the current time of the batch.
        on_variant: called with ``(j, result, error)`` as each variant is finished (on the
            compiled path one by one, on the batched plain path all at the end).
        min_batch: on the plain path, fewer variants than this run one by one on the single
            plain plan (same numbers; faster there, because numpy's cost per call exceeds
            the work of a few variants). ``1`` always runs the batched plan.

    Returns:
        A :class:`BatchResult`; failed variants are recorded in it, not raised.
    """
    model = system.build() if isinstance(system, Diagram) else system
    settings = RunSettings(solver, t_start, t_end, dt, rtol, atol, max_step, log_dt,
                           tuple(breakpoints), max_rhs=max_rhs).check()
    size = _batch_size(n, params, x0, model)
    P = variant_params(model, size, params, inputs)
    X0 = variant_states(model, size, x0)
    plan, fast_meta = choose_path(model, fast, solver)
    log = None if log is None else list(log)
    wall0 = _time.perf_counter()
    guards = bool(model.plan.n_guards)
    if plan is not None or size < min_batch or guards:
        # Zero-crossing events happen at different times in each variant: with guards,
        # the variants run one by one (sample times alone never force this).
        results, errors = _one_by_one(model, P, X0, settings, log, progress, plan, fast_meta,
                                      on_variant)
        path = ("compiled" if plan is not None else "plain, one by one (guards: events at "
                "each variant's own times)" if guards else "plain, one by one (small batch)")
        meta = {"path": path, "batch": size, "fast_path": fast_meta}
        if guards:
            meta["one_by_one"] = ("the diagram has zero-crossing guards: each variant runs "
                                  "alone, so that its events are located at its own times")
    else:
        results, errors, meta = _batched(model, P, X0, settings, log, progress, fast_meta,
                                         on_variant)
    meta["wall_time"] = _time.perf_counter() - wall0
    meta["failed"] = int(sum(e is not None for e in errors))
    return BatchResult(results, errors, meta)


def _one_by_one(model: CompiledModel, P: np.ndarray, X0: np.ndarray, settings: RunSettings,
                log: list[str] | None, progress: Progress | None, plan: Any,
                fast_meta: dict[str, Any], on_variant: OnVariant | None = None
                ) -> tuple[list[SimulationResult | None], list[SimulationError | None]]:
    """Each variant as its own run (:func:`~blocksim.run.simulate.run_context`, as ``simulate``
    does), on ``plan`` or plain."""
    results: list[SimulationResult | None] = []
    errors: list[SimulationError | None] = []
    t0, t1 = float(settings.t_start), float(settings.t_end)
    for j in range(P.shape[0]):
        ctx = RunContext(P[j].copy(), X0[j].copy())
        try:
            res = run_context(model, ctx, settings, log, None, plan, fast_meta)
            res.meta["batch"] = {"size": P.shape[0], "index": j}
            results.append(res)
            errors.append(None)
        except SimulationError as e:
            results.append(None)
            errors.append(e)
        if on_variant is not None:
            on_variant(j, results[-1], errors[-1])
        if progress is not None:
            progress(t0 + (t1 - t0) * (j + 1) / P.shape[0])
    return results, errors


def batch_hit(model: CompiledModel, P: np.ndarray) -> Any:
    """``hit(t, Xflat, due)`` over a batch: each variant's column of the flat row-major
    (n_states, N) state through the plain plan's hit bound to that variant's parameters
    (hits are rare next to right-hand-side evaluations; sample times never force the
    variants to run one by one)."""
    hits = [model.bind(P[j].copy()).hit for j in range(P.shape[0])]
    n, size = model.n_states, P.shape[0]

    def hit(t: float, Xflat: np.ndarray, due: np.ndarray) -> np.ndarray:
        X = Xflat.reshape(n, size)
        for j, h in enumerate(hits):
            col = X[:, j].copy()
            h(t, col, due)
            X[:, j] = col
        return Xflat

    return hit


def _batched(model: CompiledModel, P: np.ndarray, X0: np.ndarray, settings: RunSettings,
             log: list[str] | None, progress: Progress | None, fast_meta: dict[str, Any],
             on_variant: OnVariant | None = None
             ) -> tuple[list[SimulationResult | None], list[SimulationError | None],
                        dict[str, Any]]:
    """The batched plain path; on any failure, the variants one by one."""
    size = P.shape[0]
    times = settings.times(batch_breakpoints(model, P), model.plan.rates)
    t0, t1 = times.t0, times.t1
    keep, signals = log_layout(model, log)
    build0 = _time.perf_counter()
    bplan = BatchPlan(model, P.T, t0, X0.T)
    meta: dict[str, Any] = {"path": "plain-batched", "batch": size,
                            "build_s": _time.perf_counter() - build0,
                            "looped": bplan.looped, "forms": dict(bplan.forms),
                            "fast_path": fast_meta}
    ny = model.n_outputs
    kidx = np.arange(ny) if keep is None else np.asarray(keep)
    flat_keep = (kidx[:, None] * size + np.arange(size)[None, :]).reshape(-1)
    Xflat = np.ascontiguousarray(X0.T).reshape(-1)
    traj = Trajectory()
    hit = batch_hit(model, P) if model.plan.hybrid else None
    if hit is not None:
        meta["hits"] = "per variant (the plain plan's hit on each variant's column)"
    wall0 = _time.perf_counter()
    try:
        if settings.fixed_step:
            integrate_fixed(bplan.rhs_into, bplan.outputs, Xflat, times, settings, flat_keep,
                            progress, traj, hit)
        else:
            cidx = model.plan.layout.continuous_index  # variant j of state i: i * size + j
            integrate_adaptive(bplan.rhs, bplan.outputs, Xflat, times, settings, flat_keep,
                               progress, traj, hit=hit, continuous=None if cidx is None else (
                                   cidx[:, None] * size + np.arange(size)).reshape(-1))
    except (NonFinite, KernelFault, SolverFailure) as exc:
        # Some variant failed (or the shared step size collapsed because of one): each
        # variant alone, so that the failure is diagnosed and recorded where it belongs.
        meta["path"] = "plain, one by one after a failure in the batch"
        meta["batch_failure"] = f"{type(exc).__name__} at t = {getattr(exc, 't', float('nan')):.6g}"
        results, errors = _one_by_one(model, P, X0, settings, log, progress, None, fast_meta,
                                      on_variant)
        return results, errors, meta
    wall = _time.perf_counter() - wall0
    n_t = len(traj.t)
    t = np.array(traj.t)
    Yall = np.array(traj.Y).reshape(n_t, kidx.size, size)
    Xall = np.array(traj.X).reshape(n_t, model.n_states, size)
    states = {k: (v.start, v.stop) for k, v in model.state_slices.items()}
    results: list[SimulationResult | None] = []
    for j in range(size):
        m = base_meta(model, settings, times, fast_meta)
        m.update(wall_time=wall / size, n_rhs=traj.n_rhs, n_steps=traj.n_steps, status="ok",
                 batch={"size": size, "index": j, "path": "plain-batched"})
        results.append(SimulationResult(t, np.ascontiguousarray(Yall[:, :, j]),
                                        np.ascontiguousarray(Xall[:, :, j]), signals, states,
                                        model.state_names, m))
        if on_variant is not None:
            on_variant(j, results[-1], None)
    if progress is not None:
        progress(t1)
    return results, [None] * size, meta


__all__ = ["BatchResult", "batch_breakpoints", "simulate_batch", "variant_params",
           "variant_states"]
