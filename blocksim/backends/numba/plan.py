"""The compiled module of one model's execution plan: build it (or load it), bind the loops."""

from __future__ import annotations

import functools
import os
import re
import sys
import threading
import time as _time
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.backends.numba import cache, loops
from blocksim.backends.numba.codegen import Generated, generate
from blocksim.backends.numba.convert import Converter
from blocksim.backends.numba.intrinsics import view
from blocksim.backends.numba.rk45 import applies as rk45_applies
from blocksim.errors import FastPathError
from blocksim.plan import ExecutionPlan

if TYPE_CHECKING:
    from blocksim.backends.numba.run import FastRun
    from blocksim.run.settings import RunSettings

#: Plans with at most this many kernel calls (outputs and derivatives) inline their small
#: kernels at numba's IR level, which costs about 0.1 s of compile per call site and gives
#: the fastest code; larger plans leave the inlining to LLVM (blocksim.backends.numba.convert).
IR_INLINE_MAX_CALLS = 40

#: Plans with more kernel calls than this are not compiled: numba's and LLVM's compile time
#: grows faster than the plan (cold, on 2 cores: the 100-block chain of bench/parts/scaling.py,
#: 140 calls, about 8 s; the 1000-block one, 1,400 calls, about 67 s; the 2000-block one,
#: 2,800 calls, about 300 s), which no run of such a model wins back in a typical use. The
#: environment variable ``BLOCKSIM_FAST_MAX_CALLS`` sets another limit (0: none).
FAST_MAX_CALLS = 1500


def fast_max_calls() -> int:
    """The limit in force: ``$BLOCKSIM_FAST_MAX_CALLS`` if set (0: no limit), else
    :data:`FAST_MAX_CALLS`.

    Raises:
        FastPathError: the variable is not a whole number of 0 or more.
    """
    raw = os.environ.get("BLOCKSIM_FAST_MAX_CALLS", "").strip()
    if not raw:
        return FAST_MAX_CALLS
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value < 0:
        raise FastPathError(f"BLOCKSIM_FAST_MAX_CALLS must be a whole number of 0 or more "
                            f"(0: no limit), got {raw[:40]!r}")
    return value


def too_large(plan: ExecutionPlan, name: str) -> str | None:
    """Why the fast path does not compile ``plan`` (diagram ``name``), or ``None`` when its
    number of kernel calls is within :func:`fast_max_calls` (decided without generating or
    compiling anything)."""
    n_calls = len(plan.output_steps) + len(plan.derivative_steps)
    limit = fast_max_calls()
    if limit == 0 or n_calls <= limit:
        return None
    return (f"{name}: the plan has {n_calls} kernel calls, more than the {limit} the fast "
            f"path compiles (numba's compile time grows faster than the plan, to minutes at "
            f"this size; BLOCKSIM_FAST_MAX_CALLS={n_calls}, or 0, compiles it anyway)")


class LayoutError(RuntimeError):
    """A kernel returned a list or array of the wrong length (raised by compiled code)."""


def _leaf_label(plan: ExecutionPlan, li: int) -> str:
    return f"'{plan.layout.leaves[li]}' ({plan.layout.blocks[li].type_name})"


def build_plan(plan: ExecutionPlan, name: str, solver: str | None = None) -> FastPlan:
    """Generate, compile (or load from the disk cache) the module of ``plan`` (diagram
    ``name``). With ``solver`` (the run's), the loop it needs is compiled meanwhile in a
    worker process when neither it nor the module is cached
    (:func:`blocksim.backends.numba.loops.compile_ahead`).

    Raises:
        FastPathError: numba is missing, a block is declared not compilable, numba rejects
            a kernel (the message and ``err.blocks`` name the blocks), or the plan could not
            be built for another reason (the cache directory, say), so that ``fast="auto"``
            can always fall back to the plain path.
    """
    try:
        return _build(plan, name, solver)
    except FastPathError:
        raise
    except Exception as exc:  # never let the optional path break a run: say why instead
        raise FastPathError(f"{name}: the fast path could not be built: "
                            f"{type(exc).__name__}: {_first_line(exc)}") from exc


def _build(plan: ExecutionPlan, name: str, solver: str | None) -> FastPlan:
    try:
        import numba  # noqa: F401
    except ImportError:
        raise FastPathError("numba is not installed (pip install 'blocksim[fast]')") from None
    lay = plan.layout
    held = [li for li, b in enumerate(lay.blocks) if not getattr(b, "compilable", True)]
    if held:
        names = [lay.leaves[li] for li in held]
        raise FastPathError(
            f"{name}: the fast path cannot compile "
            + ", ".join(f"block {_leaf_label(plan, li)}" for li in held)
            + " (declared compilable = False: Python code numba cannot compile)", names)
    why = too_large(plan, name)
    if why is not None:
        raise FastPathError(why)
    t0 = _time.perf_counter()
    gen, namespace, key = _generated(plan, name)
    fresh = not cache.is_loaded(key) and not cache.module_path(key).exists()
    path = cache.module_file(key, gen.source)
    if fresh and solver is not None:  # compiled here from scratch: the loop meanwhile
        own = f"def {loops.LOCAL_LOOP}(" in gen.source and solver in _fixed_step()
        loops.compile_ahead([] if own else loops.needed(plan.hybrid, bool(plan.n_guards),
                                                        solver))
    try:
        mod, reused = cache.load_module(path, key, namespace)
    except Exception as exc:  # numba rejected something: find which block, then report it
        raise _rejected(plan, name, gen, namespace, exc) from None
    hits = sum(mod.evaluate.stats.cache_hits.values())
    info = {"used": True, "file": str(path), "compile_s": _time.perf_counter() - t0,
            "cache": "memory" if reused else ("hit" if hits else "miss")}
    return FastPlan(plan, name, mod, gen, info)


def _generated(plan: ExecutionPlan, name: str) -> tuple[Generated, dict[str, Any], str]:
    """The module's source, its namespace (the converted kernels, not compiled yet) and its
    cache key."""
    lay = plan.layout
    gen = generate(plan, name)
    n_calls = len(plan.output_steps) + len(plan.derivative_steps)
    conv = Converter(ir_inline=n_calls <= IR_INLINE_MAX_CALLS)
    namespace: dict[str, Any] = {}
    for kname, ref in gen.kernels.items():
        namespace[kname] = conv.kernel(ref.fn, f"{lay.leaves[ref.leaf]}.{ref.kind}",
                                       aliases=lay.blocks[ref.leaf].compiled_aliases)
    namespace["LayoutError"] = LayoutError
    namespace["_view"] = view
    return gen, namespace, cache.module_key(gen.source, conv.fingerprint())


_EAGER = re.compile(r'@njit\("[^"]*", cache=True\)\ndef (\w+)\(')


def module_cached(plan: ExecutionPlan, name: str, solver: str | None = None) -> bool | None:
    """Whether the compiled module of ``plan`` (diagram ``name``) and the loop a run with
    ``solver`` needs are ready without compiling: imported in this process, or in the disk
    cache (the module file and numba's index of each of its functions; the shared loop's
    index). ``None``: it cannot be told, because numba is missing or the plan cannot be
    compiled (:func:`build_plan` then says why). Generates the module's source and
    fingerprints its kernels (milliseconds); compiles and writes nothing."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    if too_large(plan, name) is not None or not all(
            getattr(b, "compilable", True) for b in plan.layout.blocks):
        return None
    try:
        gen, _, key = _generated(plan, name)
    except Exception:  # the build fails too, and says why
        return None
    hybrid, guards = plan.hybrid, bool(plan.n_guards)
    fixed = solver is not None and solver in _fixed_step()
    local = fixed and f"def {loops.LOCAL_LOOP}(" in gen.source  # the module's own loop
    if cache.is_loaded(key):
        if local:
            return bool(getattr(sys.modules[cache.module_name(key)], loops.LOCAL_LOOP).signatures)
    else:
        path = cache.module_path(key)
        if not (path.exists() and all(cache.numba_index(path, fn) for fn in (
                *_EAGER.findall(gen.source), *((loops.LOCAL_LOOP,) if local else ())))):
            return False
    if local or solver is None or (guards and not fixed):
        return True
    if solver == "Radau":  # the compiled Radau loop, in its own module
        from blocksim.backends.numba import radau

        return radau.is_cached()
    loop = (loops.loop_name(hybrid, guards) if fixed
            else "rk45" if solver == "RK45" else "rhs_finite")
    return loops.is_cached(loop)


def _fixed_step() -> tuple[str, ...]:
    from blocksim.run.solvers import FIXED_STEP

    return tuple(FIXED_STEP)


def _rejected(plan: ExecutionPlan, name: str, gen: Generated, namespace: dict[str, Any],
              exc: BaseException) -> FastPathError:
    """The error naming the blocks whose kernels numba rejects (``exc`` is numba's)."""
    from numba import types

    arr = types.Array(types.float64, 1, "C")
    users: dict[str, list[int]] = {}
    for kname, ref in gen.kernels.items():
        for step in (*plan.output_steps, *plan.derivative_steps):
            if step.kernel is ref.fn and step.leaf not in users.get(kname, []):
                users.setdefault(kname, []).append(step.leaf)
    bad: dict[int, str] = {}
    for kname, ref in gen.kernels.items():
        disp = namespace[kname]
        sig = (types.float64, arr, arr, arr, *((arr,) if ref.into else ()))
        try:
            disp.compile(sig)
        except Exception as e:  # numba's message, first line: what it could not compile
            why = f"numba cannot compile its {ref.kind}: {_first_line(e)}"
        else:
            rt = disp.overloads[sig].signature.return_type
            if ref.into or isinstance(rt, (types.BaseTuple, types.List, types.Array)):
                continue
            why = (f"its {ref.kind} returns {rt}, not a tuple or array (return (value,) for "
                   "one value)")
        for li in sorted(users.get(kname, [ref.leaf])):
            bad.setdefault(li, why)
    if not bad:
        m = re.search(r'File "[^"]*bs_[0-9a-f]+\.py", line (\d+)', str(exc))
        li = gen.line_leaf.get(int(m.group(1))) if m else None
        if li is not None:
            bad[li] = f"numba: {_first_line(exc)}"
    if not bad:
        return FastPathError(f"{name}: numba cannot compile the generated plan: "
                             f"{_first_line(exc)}")
    names = [plan.layout.leaves[li] for li in sorted(bad)]
    details = "; ".join(f"block {_leaf_label(plan, li)}: {bad[li]}" for li in sorted(bad))
    return FastPathError(f"{name}: the fast path cannot compile {details}", names)


def _first_line(exc: BaseException) -> str:
    """The informative start of numba's message (it ends with a long trace of frames)."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith(("Failed in", "During:", "File "))]
    if not lines:
        return type(exc).__name__
    text = lines[0]
    if text.endswith(":") and len(lines) > 1:  # "No implementation ... for signature:" + it
        text = f"{text} {lines[1]}"
    return text[:300]


class FastPlan:
    """A model's compiled module: right-hand side, logging outputs and integration loops.

    Built once per model (:meth:`blocksim.CompiledModel.fast_plan`) and shared by every run
    of it; it holds no run-time values. :meth:`bind` gives a run its own parameter vector and
    work array (:class:`~blocksim.backends.numba.run.FastRun`), so runs with different
    parameters may use one plan at the same time.

    Attributes:
        info: ``{"used": True, "file": ..., "compile_s": ..., "cache": "hit"|"miss"|"memory"}``.
        source: the generated module's source.
    """

    def __init__(self, plan: ExecutionPlan, name: str, module: Any, gen: Generated,
                 info: dict[str, Any]):
        self.plan = plan
        self.name = name
        self.info = info
        self.source = gen.source
        self.module = module
        self.n_work = gen.n_work
        self.n_states = plan.layout.n_states
        self.n_outputs = plan.layout.n_outputs
        self._lock = threading.Lock()
        self._ready: dict[str, Any] = {}
        #: the addresses of the module's evaluate, hit and guards (the loops call them)
        self.addresses = loops.addresses(module.evaluate, getattr(module, "hit", None),
                                         getattr(module, "guards", None))

    def bind(self, P: np.ndarray) -> FastRun:
        """The compiled functions of one run with parameter vector ``P``."""
        from blocksim.backends.numba.run import FastRun

        return FastRun(self, P)

    def _prepare(self, attr: str, signature: str, what: str) -> Any:
        """The shared loop ``attr`` (:mod:`blocksim.backends.numba.loops`), compiled or loaded
        once per process, bound to this module's functions; returns it."""
        fn = self._ready.get(attr)
        if fn is not None:
            return fn
        with self._lock:
            if attr in self._ready:
                return self._ready[attr]
            t0 = _time.perf_counter()
            try:
                if attr == loops.LOCAL_LOOP:  # the module's own (a small rhs inlined)
                    loop = getattr(self.module, attr)
                    loop.compile(signature)
                    how = "hit" if sum(loop.stats.cache_hits.values()) else "miss"
                else:
                    loop, how = loops.prepare(attr, signature)
            except Exception as exc:  # the same code for every diagram: unexpected
                raise FastPathError(f"{self.name}: numba cannot compile the {what}: "
                                    f"{_first_line(exc)}") from exc
            if attr != "rhs_finite":
                self.info["loop_compile_s"] = _time.perf_counter() - t0
                self.info["loop_cache"] = how
            fn = loops.bind(loop, self.addresses, self.n_outputs)
            self._ready[attr] = fn
        return fn

    def prepare_finite(self) -> Any:
        """Compile (or load) ``rhs_finite(t, X, dX, P, W)`` (scipy's adaptive solvers call
        it); returns it.

        Raises:
            FastPathError: numba cannot compile it (the caller falls back or reports).
        """
        return self._prepare("rhs_finite", loops.SIG_RHS_FINITE, "rhs_finite")

    def prepare_loop(self) -> Any:
        """Compile (or load) the fixed-step loop now; returns it.

        Raises:
            FastPathError: numba cannot compile it (the caller falls back or reports).
        """
        hybrid, guards = self.plan.hybrid, bool(self.plan.n_guards)
        name = loops.LOCAL_LOOP if hasattr(self.module, loops.LOCAL_LOOP) else loops.loop_name(
            hybrid, guards)
        return self._prepare(name, loops.loop_signature(hybrid, guards), "fixed-step loop")

    def prepare_rk45(self) -> Any:
        """Compile (or load) the compiled RK45 loop now; returns it.

        Raises:
            FastPathError: numba cannot compile it (the caller falls back or reports).
        """
        return self._prepare("rk45", loops.SIG_RK45_LOOP, "RK45 loop")

    def prepare_radau(self) -> Any:
        """Compile (or load) the compiled Radau loop (its own module,
        :mod:`blocksim.backends.numba.radau`) now; returns it bound to this module's
        ``evaluate``, LAPACK's LU routines and the number of outputs.

        Raises:
            FastPathError: numba cannot compile it (the caller falls back or reports).
        """
        fn = self._ready.get("radau")
        if fn is not None:
            return fn
        with self._lock:
            if "radau" in self._ready:
                return self._ready["radau"]
            from blocksim.backends.numba import lapack, radau

            t0 = _time.perf_counter()
            try:
                loop, how = radau.prepare()
            except Exception as exc:  # the same code for every diagram: unexpected
                raise FastPathError(f"{self.name}: numba cannot compile the Radau loop: "
                                    f"{_first_line(exc)}") from exc
            self.info["loop_compile_s"] = _time.perf_counter() - t0
            self.info["loop_cache"] = how
            fn = functools.partial(loop, self.addresses, lapack.addresses(), self.n_outputs)
            self._ready["radau"] = fn
        return fn

    def radau_applies(self, settings: RunSettings, jac: dict[str, Any] | None) -> bool:
        """Whether the compiled Radau loop reproduces scipy's Radau for these settings and
        Jacobian options (``solver_jacobian``'s): as :meth:`rk45_applies`, and a dense
        Jacobian (:func:`blocksim.backends.numba.radau.applies`); otherwise use scipy on the
        compiled right-hand side."""
        from blocksim.backends.numba.radau import applies

        return applies(self.n_states, settings.rtol, settings.atol, settings.max_step, jac)

    def rk45_applies(self, settings: RunSettings) -> bool:
        """Whether the compiled RK45 loop reproduces scipy's RK45 for these settings (it does
        except for corner cases scipy warns about or rejects: no states, ``rtol`` below
        ``100 eps``, a non-positive ``max_step``); otherwise use scipy on the compiled
        right-hand side."""
        return rk45_applies(self.n_states, settings.rtol, settings.atol, settings.max_step)


__all__ = ["FAST_MAX_CALLS", "FastPlan", "LayoutError", "build_plan", "fast_max_calls",
           "module_cached", "too_large"]
