"""What ``fast="auto"`` does when the compiled module is not cached: a short run does not wait.

Compiling a diagram's numba module takes seconds to minutes (cold, on 2 cores: 3 s of CPU for
a 5-call diagram, 26 s for the AHV loop, 17 times that in wall time at load 10), while a short
run on the plain path takes a fraction of a second. So under ``"auto"``:

- the compiled module is cached (on disk, or already loaded in this process), numba is not
  installed, or the model cannot compile: as before (:func:`blocksim.run.paths.choose_path`:
  compiled when it can, plain with the reason otherwise);
- it is not cached: the run starts on the plain path, watched by a :class:`Probe`. A run that
  ends within the probe's budget (:data:`PROBE_S` of wall time from its first right-hand-side
  evaluation) is the result: ``meta["fast_path"]`` says ``"path": "plain"`` and ``"reason":
  "short run, compiled module not cached; the probe finished in 0.4 s, inside its 1.5 s (run
  wall time 0.6 s)"``. Otherwise, at the budget and again whenever the run's wall time
  doubles, :func:`decide` extrapolates the plain CPU time left from the fraction of the
  horizon done (exact for a fixed-step run, whose evaluations are spread evenly over the
  horizon; an estimate for an adaptive one) and compares it with the expected CPU time of the
  compile (:func:`estimate_compile_s`) plus the compiled run (the plain run's extrapolated
  total over :data:`COMPILED_SPEEDUP`). Runs still planned (:func:`planned_runs`) and the
  model's earlier plain runs in this process count on the plain side. When compiling is
  shorter, the plain run stops, its partial result is dropped, and the run starts again
  compiled: its result is the compiled path's, bit for bit what ``fast=True`` gives
  (``meta["fast_path"]["policy"]`` says why). Otherwise it goes on plain to the end.

CPU time, not wall time, is compared: the plain run and the compile are both single-threaded
work that a loaded machine slows alike, so constants measured at one load hold at another.
The rule is deterministic given the timings; the clocks are injectable (:class:`Probe`), so
its tests use no real time. ``fast=True`` always compiles, ``fast=False`` never does; batched
runs and campaigns choose their path themselves (:func:`blocksim.run.paths.choose_path`).

Whether the module is cached is the backend's answer
(:func:`blocksim.backends.numba.plan.module_cached`, through :func:`module_cached`), taken
without compiling or writing anything.
"""

from __future__ import annotations

import dataclasses
import math
import time
import types
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any

from blocksim.errors import SimulationError
from blocksim.run.settings import FIXED_STEP

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel
    from blocksim.plan import ExecutionPlan
    from blocksim.run.settings import RunSettings

#: Wall-clock budget [s] of the plain probe: a run that ends within it never waits for a
#: compile, and a long run loses at most this much (plus the checks' doublings) before it
#: starts again compiled.
PROBE_S = 1.5

#: The CPU time [s] of a cold compile of a plan's module and the loop its run needs:
#: ``COMPILE_LOOP_S[loop] + COMPILE_PER_CALL_S * calls + COMPILE_PER_KB_S * kB``, where ``loop``
#: is ``"fixed"`` (the RK4/Euler loop), ``"rk45"`` (the compiled RK45 loop), ``"radau"`` (the
#: compiled Radau loop, plus :data:`RADAU_LOOP_COLD_S` while it is not cached) or ``"scipy"``
#: (a finite-checking right-hand side for scipy's other solvers), ``calls`` the number of kernel
#: calls (output and derivative steps) and ``kB`` the bytecode of the kernels and of the
#: Python functions they reach (:func:`kernel_code_size`): the AHV plant's generated
#: equations, 4 calls but 16 kB, compile for longer than a 140-call chain of small blocks.
#: The non-negative least-squares fit of ``python -m bench.parts.compile_cost`` (CPU time of
#: the compile, empty caches, each case in a fresh interpreter: the bicycle, servo, td-ndo,
#: fig2 NDO with RK45 and DOP853, AHV plant, Figure 1 AHV loop and a 100-block chain),
#: measured on the 2-core AMD EPYC at load 1.8 (CPU seconds, which the load hardly changes),
#: rounded. Measured and fitted (s of CPU): bicycle 1.5 (1.4), servo 2.1 (2.2), td-ndo 3.5
#: (3.1), fig2 NDO RK45 1.1 (0.6) and DOP853 1.3 (1.3), AHV plant 5.2 (6.4), Figure 1 AHV loop
#: 14.6 (14.0), 100-block chain 6.4 (6.7). The RK45 loop's share fits to zero: a cold build
#: compiles it in a worker process beside the module (``loops.compile_ahead``). Rerun it after
#: a change to the compiled path's code generation.
COMPILE_LOOP_S = {"fixed": 1.1, "rk45": 0.0, "scipy": 0.7, "radau": 0.0}

#: The CPU time [s] of compiling the Radau loop (:mod:`blocksim.backends.numba.radau`), once
#: per machine: added to the estimate of a Radau run while it is not cached. Measured on the
#: 2-core AMD EPYC (empty caches, a fresh interpreter: 14.0 s of CPU); its ``COMPILE_LOOP_S``
#: entry is, as the RK45 loop's, what is left when the loop is cached.
RADAU_LOOP_COLD_S = 14.0
COMPILE_PER_CALL_S = 0.035
COMPILE_PER_KB_S = 0.39

#: How many times faster the compiled run is than the plain one, for the policy's estimate of
#: the compiled run's time. A low figure, on purpose: the AHV loop's 300 s RK45 run takes
#: about 16 s of CPU plain (the probe's extrapolation, load 7) and 0.6-1.4 s compiled (the
#: main job's wall_time per run), 11-25x.
COMPILED_SPEEDUP = 10.0

_NATIVE = {"math", "cmath", "numpy", "numba", "operator", "builtins"}


class ProbeStop(BaseException):  # noqa: N818 (not an error: the run is restarted compiled)
    """Raised inside a probed plain run when compiling is the shorter way to its end.

    A ``BaseException``, so that the solvers' handlers of failing kernels let it through
    untouched; :func:`blocksim.simulate` catches it and runs again compiled.
    """

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclasses.dataclass(frozen=True)
class Verdict:
    """A decision of :func:`decide`: go on plain (``plain``) or compile, and why, in words."""

    plain: bool
    reason: str
    plain_left_s: float
    compiled_s: float


def loop_kind(plan: ExecutionPlan, solver: str) -> str:
    """The compiled loop a run with ``solver`` needs: ``"fixed"``, ``"rk45"``, ``"radau"``,
    ``"scipy"`` (as :func:`blocksim.run.paths.choose_path` prepares it; a run with
    zero-crossing guards steps scipy's solver)."""
    if solver in FIXED_STEP:
        return "fixed"
    if solver == "RK45" and not plan.n_guards:
        return "rk45"
    if solver == "Radau" and not plan.n_guards:
        return "radau"
    return "scipy"


def kernel_code_size(plan: ExecutionPlan) -> int:
    """Bytes of bytecode of ``plan``'s distinct kernels and of the Python functions they
    reach through their globals, closures and the attributes they use of modules and classes
    (what numba compiles into the module; numpy, math and numba themselves not counted)."""
    seen: set[int] = set()
    total = 0
    stack: list[Any] = [s.kernel for s in (*plan.output_steps, *plan.derivative_steps)]
    while stack:
        fn = stack.pop()
        fn = _attr(fn, "py_func") or fn  # a numba dispatcher: its Python function
        if not isinstance(fn, types.FunctionType) or id(fn) in seen:
            continue
        seen.add(id(fn))
        codes = list(_codes(fn.__code__))
        total += sum(len(c.co_code) for c in codes)
        names = set().union(*(c.co_names for c in codes))
        refs = [fn.__globals__.get(n) for n in names]
        for cell in fn.__closure__ or ():
            try:
                refs.append(cell.cell_contents)
            except ValueError:  # an empty cell
                continue
        for v in refs:
            if isinstance(v, types.FunctionType) or _attr(v, "py_func") is not None:
                stack.append(v)
            elif isinstance(v, (type, types.ModuleType)) and not _native(v):
                stack.extend(_attr(v, n) for n in names)
    return total


def _attr(obj: Any, name: str) -> Any:
    """``obj.name``, or ``None`` when it is missing or its lookup raises."""
    try:
        return getattr(obj, name, None)
    except Exception:  # a descriptor that raises: nothing to count
        return None


def _codes(code: types.CodeType) -> Iterator[types.CodeType]:
    yield code
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            yield from _codes(c)


def _native(obj: Any) -> bool:
    name = obj.__name__ if isinstance(obj, types.ModuleType) else obj.__module__
    return name.split(".")[0] in _NATIVE


def estimate_compile_s(plan: ExecutionPlan, solver: str) -> float:
    """The expected cold compile time [s] of ``plan``'s module and the loop of ``solver``
    (see :data:`COMPILE_LOOP_S`)."""
    calls = len(plan.output_steps) + len(plan.derivative_steps)
    kind = loop_kind(plan, solver)
    cold = RADAU_LOOP_COLD_S if kind == "radau" and not radau_loop_cached() else 0.0
    return (COMPILE_LOOP_S[kind] + cold + COMPILE_PER_CALL_S * calls
            + COMPILE_PER_KB_S * kernel_code_size(plan) / 1000.0)


def radau_loop_cached() -> bool:
    """Whether the per-machine Radau loop is compiled and cached (False without numba)."""
    from blocksim.backends.numba import numba_available

    if not numba_available():
        return False
    from blocksim.backends.numba.radau import is_cached

    return bool(is_cached())


def decide(elapsed: float, done: float, compile_s: float, runs: int = 1, spent: float = 0.0,
           speedup: float = COMPILED_SPEEDUP) -> Verdict:
    """Go on plain or compile, after ``elapsed`` seconds of a plain run that has done the
    fraction ``done`` (0 to 1) of its horizon; ``compile_s`` is the expected compile time.
    The seconds are CPU seconds (:class:`Probe`): the plain run and the compile are both
    single-threaded work that a loaded machine slows alike, so the comparison holds at any
    load, with constants measured at one.

    With ``total = elapsed / done`` the run's extrapolated plain time, the plain way costs
    ``total - elapsed`` more for this run, ``total`` for each of the ``runs - 1`` runs of the
    model still planned after it (:func:`planned_runs`), and ``spent``, the plain time the
    model's earlier runs in this process took, stands for as much again to come (the
    ski-rental rule: once plain runs have cost about a compile, compile). The compiled way
    costs ``compile_s`` plus ``runs`` runs at ``speedup`` times the plain speed. Plain wins
    ties; nothing done yet means an unbounded plain time left: compile.
    """
    total = elapsed / done if done > 0 else math.inf
    runs = max(int(runs), 1)
    plain_left = max(total - elapsed, 0.0) + (runs - 1) * total + spent
    compiled = compile_s + runs * total / speedup
    more = (f" and {runs - 1} more run{'s' if runs > 2 else ''} planned" if runs > 1 else "")
    past = f", {spent:.2g} s of CPU spent plain before" if spent > 0 else ""
    words = (f"after {elapsed:.2g} s of CPU the plain run had done {100 * done:.3g} % of the "
             f"horizon{more}{past}: about {plain_left:.2g} s left plain, against about "
             f"{compiled:.2g} s compiled ({compile_s:.2g} s compile + the run{'s' * (runs > 1)})")
    if plain_left <= compiled:
        return Verdict(True, f"compiled module not cached; {words}: went on plain",
                       plain_left, compiled)
    return Verdict(False, f"compiled module not cached; {words}: compiled", plain_left,
                   compiled)


_RUNS: ContextVar[int] = ContextVar("blocksim_planned_runs", default=1)
_SPENT: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()


@contextmanager
def planned_runs(n: int) -> Iterator[None]:
    """Within the ``with`` block, each ``fast="auto"`` run of a model counts ``n`` runs of it,
    this one included, when it weighs the plain path against a compile (a runner that
    simulates one model ``n`` times says so; the count goes down by one after each run).

    Raises:
        ValueError: ``n`` is not a whole number of at least 1.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"planned_runs needs a whole number of at least 1, got {n!r}")
    token = _RUNS.set(n)
    try:
        yield
    finally:
        _RUNS.reset(token)


def spent_plain_s(model: CompiledModel) -> float:
    """The CPU time [s] of ``model``'s probed plain runs in this process (:func:`decide`'s
    ``spent``)."""
    return _SPENT.get(model, 0.0)


class Probe:
    """Watches a plain run through its right-hand side (:meth:`wrap`) and stops it
    (:class:`ProbeStop`) when :func:`decide` says compiling is shorter.

    The clocks start at the first right-hand-side evaluation (so imports and the plain path's
    code generation are not counted). The first decision is taken after ``budget`` seconds of
    wall time (``clock``), the next ones each time the wall time doubles; each decision
    weighs the run's CPU time (``cpu``, the process's) against the CPU time of a compile
    (:data:`COMPILE_LOOP_S`). ``runs`` and ``spent`` are :func:`decide`'s. The clocks are
    injectable (tests; ``cpu`` defaults to ``clock`` when only that is given); ``meta`` is the
    run's ``meta["fast_path"]``, updated in place. A probe made with ``spent >= compile_s``
    has decided before the run (``verdict``): compile.
    """

    def __init__(self, t0: float, t1: float, compile_s: float, budget: float = PROBE_S,
                 clock: Callable[[], float] | None = None, runs: int = 1, spent: float = 0.0,
                 cpu: Callable[[], float] | None = None) -> None:
        self.t0, self.t1 = float(t0), float(t1)
        self.compile_s = float(compile_s)
        self.budget = float(budget)
        self.clock = clock or time.perf_counter
        self.cpu = cpu or (clock if clock is not None else time.process_time)
        self.cpu_start = 0.0
        self.runs, self.spent = max(int(runs), 1), float(spent)
        self.start: float | None = None
        self.t_first = self.t0
        self.next_check = -math.inf  # set by the first evaluation
        self.verdict: Verdict | None = None
        self.meta: dict[str, Any] = {
            "used": False, "path": "plain", "cache": "miss",
            "reason": f"compiled module not cached; running plain, decision after "
                      f"{self.budget:.2g} s (about {self.compile_s:.2g} s to compile)",
            "probe_s": self.budget, "compile_estimate_s": self.compile_s}
        if self.spent >= self.compile_s:
            self.verdict = Verdict(
                False, f"compiled module not cached; this model's plain runs in this process "
                       f"took {self.spent:.2g} s of CPU, about a compile "
                       f"({self.compile_s:.2g} s) already: compiled", math.inf, self.compile_s)

    def wrap(self, fns: Any) -> Any:
        """``fns`` (the plain path's :class:`~blocksim.backends.generated.BoundFunctions`)
        with ``rhs`` and ``rhs_into`` watched."""
        rhs, rhs_into = fns.rhs, fns.rhs_into
        clock, check = self.clock, self.check

        def watched_rhs(t: float, X: Any) -> Any:
            if clock() >= self.next_check:
                check(t)
            return rhs(t, X)

        def watched_rhs_into(t: float, X: Any, dX: Any) -> Any:
            if clock() >= self.next_check:
                check(t)
            return rhs_into(t, X, dX)

        return dataclasses.replace(fns, rhs=watched_rhs, rhs_into=watched_rhs_into)

    def check(self, t: float) -> None:
        """At a decision time: decide, and raise :class:`ProbeStop` to compile."""
        now = self.clock()
        if self.start is None:  # the first evaluation: the clocks start
            self.start, self.t_first = now, float(t)
            self.cpu_start = self.cpu()
            self.next_check = now + self.budget
            return
        elapsed = now - self.start
        used = self.cpu_used()
        span = self.t1 - self.t_first
        done = min(max((float(t) - self.t_first) / span, 0.0), 1.0) if span > 0 else 1.0
        verdict = decide(used, done, self.compile_s, self.runs, self.spent)
        self.verdict = verdict
        self.next_check = self.start + 2.0 * elapsed
        self.meta.update(reason=verdict.reason, probe_elapsed_s=elapsed, probe_cpu_s=used,
                         done=done)
        if not verdict.plain:
            raise ProbeStop(verdict.reason)

    def cpu_used(self) -> float:
        """CPU seconds since the first evaluation (0 before it)."""
        return self.cpu() - self.cpu_start if self.start is not None else 0.0

    def finished(self, wall: float, ok: bool = True) -> dict[str, Any]:
        """The ``meta["fast_path"]`` of a run that ended on the plain path (``wall``: its
        ``wall_time``); updated in place and returned."""
        if self.verdict is None:
            how = "finished" if ok else "failed"
            probe = self.clock() - self.start if self.start is not None else 0.0
            self.meta.update(probe_elapsed_s=probe, probe_cpu_s=self.cpu_used())
            self.meta["reason"] = (f"short run, compiled module not cached; the probe "
                                   f"{how} in {probe:.2g} s, inside its {self.budget:.2g} s "
                                   f"(run wall time {wall:.2g} s)")
        return self.meta

    def run(self, model: CompiledModel, plain_run: Callable[[], Any]) -> Any:
        """``plain_run()`` (the plain run of ``model`` with this probe's :meth:`wrap`), its
        result's ``meta["fast_path"]`` completed (:meth:`finished`) and its time recorded
        (:func:`record_run`); ``None`` when the probe stopped it to compile. A failing run's
        :class:`~blocksim.errors.SimulationError` goes through, its meta completed."""
        try:
            result = plain_run()
        except SimulationError as err:
            if err.result is not None:
                wall = float(err.result.meta.get("wall_time", 0.0))
                self.finished(wall, ok=False)
                record_run(model, self, self.cpu_used())
            raise
        except ProbeStop:
            record_run(model, self, self.cpu_used())
            return None
        self.finished(float(result.meta["wall_time"]))
        record_run(model, self, self.cpu_used())
        return result

    def compiled(self, info: dict[str, Any]) -> dict[str, Any]:
        """The ``meta["fast_path"]`` of the compiled run that follows a stopped probe:
        the compiled plan's ``info`` with the probe's decision (``"policy"``)."""
        out = dict(info, path="compiled" if info.get("used") else "plain")
        if self.verdict is not None:
            out["policy"] = self.verdict.reason
            out["probe_elapsed_s"] = self.meta.get("probe_elapsed_s", 0.0)
            out["probe_cpu_s"] = self.meta.get("probe_cpu_s", 0.0)
        return out


def plain_probe(model: CompiledModel, fast: Any, settings: RunSettings,
                clock: Callable[[], float] | None = None, budget: float = PROBE_S,
                cpu: Callable[[], float] | None = None) -> Probe | None:
    """The probe a run of ``model`` starts with, or ``None`` to choose its path as before
    (``fast`` is not ``"auto"``, or the module is cached, or the fast path cannot be built).
    A probe whose ``verdict`` is already set (this model's plain runs took about a compile)
    means: compile without a probe."""
    from blocksim.run.paths import default_fast, parse_fast

    mode = default_fast() if fast is None else parse_fast(fast)
    # A model whose fast plan was built or refused in this process: choose_path knows at once
    # (CompiledModel.fast_plan_known; read with a default while that property is new).
    known = getattr(model, "fast_plan_known", False)
    if mode != "auto" or known or module_cached(model, settings) is not False:
        return None  # as before: compiled when it can, else plain with the reason
    return Probe(settings.t_start, settings.t_end,
                 estimate_compile_s(model.plan, settings.solver), budget, clock,
                 runs=_RUNS.get(), spent=spent_plain_s(model), cpu=cpu)


def record_run(model: CompiledModel, probe: Probe, cpu: float) -> None:
    """After a run of ``model`` watched by ``probe`` (``cpu``: the CPU seconds its plain
    integration took, the whole run or the stopped probe): they count for later runs of it
    (:func:`decide`'s ``spent``), and one planned run is done (:func:`planned_runs`)."""
    _SPENT[model] = spent_plain_s(model) + max(float(cpu), 0.0)
    runs = _RUNS.get()
    if runs > 1:
        _RUNS.set(runs - 1)


def module_cached(model: CompiledModel, settings: RunSettings) -> bool | None:
    """Whether the compiled module of ``model`` and the loop ``settings`` need are cached
    (:func:`blocksim.backends.numba.plan.module_cached`: loaded in this process, or on disk;
    compiles and writes nothing). ``None``: cannot be told, because numba is missing or the
    model cannot be compiled (the path is then chosen as before, with its reason)."""
    from blocksim.backends.numba import numba_available

    if not numba_available():
        return None
    from blocksim.backends.numba.plan import module_cached as backend_module_cached

    return backend_module_cached(model.plan, model.name, settings.solver)


__all__ = ["COMPILED_SPEEDUP", "COMPILE_LOOP_S", "COMPILE_PER_CALL_S", "COMPILE_PER_KB_S",
           "PROBE_S", "RADAU_LOOP_COLD_S", "Probe", "ProbeStop", "Verdict", "decide",
           "estimate_compile_s", "kernel_code_size", "loop_kind", "module_cached",
           "plain_probe", "planned_runs", "radau_loop_cached", "record_run", "spent_plain_s"]
