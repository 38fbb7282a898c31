"""The integration loops, compiled once per machine and shared by every diagram.

The fixed-step RK4/Euler loop (with its sample-hit and guard variants), ``rhs_finite`` and the
RK45 loop (:mod:`blocksim.backends.numba.rk45`) do not depend on a diagram: they call its
right-hand side and outputs (its ``evaluate``), ``hit`` and ``guards``. Compiled inside each
diagram's module, numba
linked and LLVM re-optimised and re-emitted the whole right-hand side (with every kernel it
calls) once more per loop; for the AHV diagram that was a third of its cold compile, and a
new small diagram paid about as much for its loops as for its own code.

Here they form one fixed module (written to the disk cache like a generated one,
:mod:`blocksim.backends.numba.cache`, keyed by its source, so numba caches its machine code
once per machine). A loop takes the diagram's functions as addresses (``F``, an int64 array:
``evaluate`` for the right-hand side, for the outputs, ``hit``, ``guards``) and calls them
through a pointer with numba's own calling convention
(:func:`blocksim.backends.numba.intrinsics.call_evaluate`): the same machine
code as a linked call, exceptions included, so results are bit for bit the same. ``NY`` (the
number of outputs the loops check for finite values) is an argument too.

:func:`bind` returns a loop with ``F`` and ``NY`` given, called with the arguments the
generated loops took before.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import threading
from collections.abc import Iterable
from typing import Any

import numpy as np

from blocksim.backends.numba import cache
from blocksim.backends.numba.rk45 import SIG_RK45, rk45_source

#: The arguments every loop takes first: the functions' addresses and the number of outputs.
LEAD = "int64[::1], int64, "

SIG_RHS_FINITE = ("boolean(" + LEAD + "float64, float64[::1], float64[::1], float64[::1], "
                  "float64[::1])")
SIG_INTEGRATE = ("int64(" + LEAD + "float64[::1], float64[::1], boolean[::1], int64, int64, "
                 "boolean, float64[::1], float64[::1], float64[::1], float64[:, ::1], "
                 "int64[::1], float64[::1], float64[:, ::1], float64[:, ::1], int64[::1])")
#: The fixed-step loop of a plan with sample rates: also the hit row of every grid point
#: (-1: none) and the due flags of every hit (blocksim.run.hits).
SIG_INTEGRATE_HYBRID = SIG_INTEGRATE[:-1] + ", int64[::1], int64[:, ::1])"
#: ... and of a plan with guards: each guard's side and level (updated in place), direction,
#: and a buffer for the guards' values (blocksim.run.events).
GUARD_ARGS = ", float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_RK45_LOOP = SIG_RK45.replace("int64(", "int64(" + LEAD, 1)

#: Slots of ``F``.
F_RHS, F_OUTPUTS, F_HIT, F_GUARDS = range(4)

_HEAD = '''"""blocksim's integration loops (written by blocksim.backends.numba.loops; do not edit).

Shared by every diagram: they call its functions by address (F) through
blocksim.backends.numba.intrinsics."""

import math

import numpy as np
from numba import njit

from blocksim.backends.numba.intrinsics import call_evaluate, call_guards, call_hit


@njit(cache=True)
def rhs_finite(F, NY, t, X, dX, P, W):
    """rhs, then whether X and dX are all finite (for the adaptive solvers)."""
    call_evaluate(F[0], t, X, dX, P, W, 0)
    for m in range(X.shape[0]):
        if not (math.isfinite(X[m]) and math.isfinite(dX[m])):
            return False
    return True
'''

_LOOP = '''

@njit(cache=True)
def integrate(F, NY, grid, t_hi_of, log_mask, i0, i1, rk4, X, P, W, K, keep, TLOG, XLOG, YLOG, ST):
    """Steps i0 .. i1-1 of a fixed-step run; the arithmetic of blocksim.run.solvers.integrate_fixed.

    Returns 0 when done, 1 when a logged output is not finite at step ST[0], 2 when the
    state is not finite after step ST[0]. ST[1] counts the samples logged so far; on an
    exception ST[0] is the step that raised.
    """
    n = X.shape[0]
    nk = keep.shape[0]
    k1 = K[0]
    k2 = K[1]
    k3 = K[2]
    k4 = K[3]
    xs = K[4]
    j = ST[1]
    for i in range(i0, i1):
        ST[0] = i
        t = grid[i]
        h = grid[i + 1] - t
        t_hi = t_hi_of[i]
        call_evaluate(F[0], t, X, k1, P, W, 0)
        if log_mask[i]:
            call_evaluate(F[1], t, X, X, P, W, 1)
            for m in range(NY):
                if not math.isfinite(W[m]):
                    return 1
            TLOG[j] = t
            for m in range(n):
                XLOG[j, m] = X[m]
            for m in range(nk):
                YLOG[j, m] = W[keep[m]]
            j += 1
            ST[1] = j
        if rk4:
            hh = 0.5 * h
            th = t + hh
            for m in range(n):
                xs[m] = k1[m] * hh + X[m]
            call_evaluate(F[0], th, xs, k2, P, W, 0)
            for m in range(n):
                xs[m] = k2[m] * hh + X[m]
            call_evaluate(F[0], th, xs, k3, P, W, 0)
            for m in range(n):
                xs[m] = k3[m] * h + X[m]
            call_evaluate(F[0], t_hi, xs, k4, P, W, 0)
            h6 = h / 6.0
            for m in range(n):
                d = ((k1[m] + k4[m]) + (k2[m] + k3[m]) * 2.0) * h6
                xs[m] = X[m]
                X[m] += d
        else:
            for m in range(n):
                xs[m] = X[m]
                X[m] += k1[m] * h
        for m in range(n):
            if not math.isfinite(X[m]):
                return 2
    ST[0] = i1
    return 0
'''

_HEADER = "def integrate(F, NY, grid, t_hi_of, log_mask, i0, i1, rk4, X, P, W, K, keep, TLOG, "


def hybrid_loop(loop: str) -> str:
    """The fixed-step loop calling ``hit`` at the grid points ``HR`` flags (status 3: the
    state is not finite after the hit of step ``ST[0]``; ``ST[2]`` is 1 inside a hit)."""
    assert _HEADER in loop
    out = loop.replace(_HEADER + "XLOG, YLOG, ST):", _HEADER + "XLOG, YLOG, ST, HR, DUE):", 1)
    anchor = "        t_hi = t_hi_of[i]\n"
    body = ("        if HR[i] >= 0:\n"
            "            for m in range(n):\n"
            "                xs[m] = X[m]\n"
            "            ST[2] = 1\n"
            "            call_hit(F[2], t, X, P, W, DUE[HR[i]])\n"
            "            ST[2] = 0\n"
            "            for m in range(n):\n"
            "                if not math.isfinite(X[m]):\n"
            "                    return 3\n")
    assert anchor in out
    return out.replace(anchor, anchor + body, 1)


_SIDES = ("{i}for q in range(G.shape[0]):\n"
          "{i}    rel = G[q] - LEVEL[q]\n"
          "{i}    if rel > 0.0:\n"
          "{i}        SIDE[q] = 1.0\n"
          "{i}    elif rel < 0.0:\n"
          "{i}        SIDE[q] = -1.0\n"
          "{i}    if LEVEL[q] != 0.0 and SIDE[q] * G[q] > 0.0:\n"
          "{i}        LEVEL[q] = 0.0\n")


def guard_loop(loop: str, hybrid: bool) -> str:
    """The fixed-step loop checking the guards after every step (blocksim.run.events): it
    returns 4 at a crossing in a guard's direction after step ``ST[0]`` (the step's start
    state in ``K[4]``, ``f`` there in ``K[0]``, its end in ``X``), for Python to locate the
    event; otherwise it updates the guards' sides, as after a hit."""
    tail = "YLOG, ST, HR, DUE):" if hybrid else "YLOG, ST):"
    assert tail in loop
    out = loop.replace(tail, tail[:-2] + ", SIDE, LEVEL, DIRS, G):", 1)
    if hybrid:
        anchor = "            ST[2] = 0\n"
        assert anchor in out
        out = out.replace(anchor, anchor + "            call_guards(F[3], t, X, P, W, G)\n"
                          + _SIDES.format(i="            "), 1)
    anchor = ("            if not math.isfinite(X[m]):\n"
              "                return 2\n    ST[0] = i1\n")
    assert anchor in out
    check = ("        call_guards(F[3], grid[i + 1], X, P, W, G)\n"
             "        for q in range(G.shape[0]):\n"
             "            s = SIDE[q]\n"
             "            if s != 0.0 and s * (G[q] - LEVEL[q]) <= 0.0 and (\n"
             "                    DIRS[q] == 0.0 or DIRS[q] == -s):\n"
             "                ST[0] = i\n"
             "                return 4\n" + _SIDES.format(i="        "))
    head = anchor[:-len("    ST[0] = i1\n")]
    return out.replace(anchor, head + check + "    ST[0] = i1\n", 1)


def loop_name(hybrid: bool, guards: bool) -> str:
    """The fixed-step loop's name in the module for a plan with or without rates and guards."""
    return "integrate" + ("_hybrid" if hybrid else "") + ("_guards" if guards else "")


def loop_signature(hybrid: bool, guards: bool) -> str:
    """The fixed-step loop's signature for a plan with or without rates and guards."""
    sig = SIG_INTEGRATE_HYBRID if hybrid else SIG_INTEGRATE
    return sig[:-1] + GUARD_ARGS if guards else sig


def loops_source() -> str:
    """The loop module's source: ``rhs_finite``, the four fixed-step variants, ``rk45``."""
    parts = [_HEAD]
    for hybrid in (False, True):
        for guards in (False, True):
            loop = hybrid_loop(_LOOP) if hybrid else _LOOP
            if guards:
                loop = guard_loop(loop, hybrid)
            parts.append(loop.replace("def integrate(", f"def {loop_name(hybrid, guards)}(", 1))
    parts.append(rk45_source())
    return "\n".join(parts)


_lock = threading.Lock()
_module: list[Any] = []


def loops_module() -> Any:
    """The loop module (written to the cache directory and imported once per process; its
    functions compile, or load from numba's cache, when :func:`prepare` first asks)."""
    if _module:
        return _module[0]
    with _lock:
        if not _module:
            source = loops_source()
            key = cache.module_key(source, "loops")
            mod, _ = cache.load_module(cache.module_file(key, source), key, {})
            _module.append(mod)
    return _module[0]


def signature_of(name: str) -> str:
    """The signature the loop module's function ``name`` is compiled for."""
    if name == "rk45":
        return SIG_RK45_LOOP
    if name == "rhs_finite":
        return SIG_RHS_FINITE
    return loop_signature("_hybrid" in name, name.endswith("_guards"))


def is_cached(name: str) -> bool:
    """Whether numba's disk cache holds the loop module's function ``name`` for this
    machine (its index, current for the module file; reads one small file)."""
    fn = getattr(loops_module(), name)
    if fn.signatures:
        return True
    try:  # numba's own check of its index: present and made from this very file
        return bool(fn._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - numba's internals moved, or no cache: say no
        return False


def needed(hybrid: bool, guards: bool, solver: str) -> list[str]:
    """The loop a run with ``solver`` prepares and that is worth compiling ahead (the RK45
    loop, the fixed-step loop; ``rhs_finite`` compiles in a fraction of a second)."""
    from blocksim.run.solvers import FIXED_STEP

    if solver in FIXED_STEP:
        return [loop_name(hybrid, guards)]
    if solver == "RK45" and not guards:
        return ["rk45"]
    return []


_workers: dict[str, subprocess.Popen] = {}

_WORKER = ("import sys\n"
           "from blocksim.backends.numba import loops\n"
           "for name in sys.argv[1:]:\n"
           "    loops.prepare(name, loops.signature_of(name))\n")


def compile_ahead(names: Iterable[str]) -> list[str]:
    """Compile the loop module's functions ``names`` that numba's cache does not hold in a
    worker process, while this one compiles a diagram's module (numba compiles on one core;
    a cold compile of the AHV diagram and its RK45 loop is otherwise one after the other).
    The worker fills numba's disk cache (its files are written atomically); :func:`prepare`
    waits for it, then loads. Returns the names it compiles. ``BLOCKSIM_COMPILE_AHEAD=0``
    turns this off."""
    if os.environ.get("BLOCKSIM_COMPILE_AHEAD", "1").strip() == "0":
        return []
    todo = [n for n in names if n not in _workers and not is_cached(n)]
    if not todo:
        return []
    try:
        proc = subprocess.Popen([sys.executable, "-c", _WORKER, *todo],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:  # no process to spare: compiled here when needed, as before
        return []
    for n in todo:
        _workers[n] = proc
    return todo


def _wait_for_worker(name: str) -> None:
    proc = _workers.get(name)
    if proc is None:
        return
    try:
        proc.wait()
    except BaseException:  # Ctrl-C while waiting: the worker goes too
        proc.kill()
        raise
    finally:
        _workers.pop(name, None)


def prepare(attr: str, signature: str) -> tuple[Any, str]:
    """The loop module's function ``attr`` compiled for ``signature`` (or loaded from numba's
    cache, after a worker of :func:`compile_ahead` finished filling it); ``(dispatcher,
    "hit" | "miss" | "ahead" | "memory")``."""
    fn = getattr(loops_module(), attr)
    ahead = attr in _workers
    _wait_for_worker(attr)
    with _lock:
        if fn.signatures:
            return fn, "memory"
        fn.compile(signature)
    if sum(fn.stats.cache_hits.values()):
        return fn, "ahead" if ahead else "hit"
    return fn, "miss"


def addresses(evaluate: Any, hit: Any = None, guards: Any = None) -> np.ndarray:
    """``F``: the addresses of a module's compiled ``evaluate(t, X, dX, P, W, mode)`` (for
    the right-hand side, mode 0, and for the outputs, mode 1), ``hit`` and ``guards`` (0 for
    one it has not)."""
    from blocksim.backends.numba.intrinsics import address

    return np.array([address(f) if f is not None else 0
                     for f in (evaluate, evaluate, hit, guards)], dtype=np.int64)


def bind(fn: Any, F: np.ndarray, ny: int) -> Any:
    """``fn`` with the lead arguments ``F`` and ``NY`` given (keep the functions ``F``
    points to alive as long as the result)."""
    return functools.partial(fn, F, int(ny))


def bind_rk45(evaluate: Any, ny: int) -> Any:
    """The shared RK45 loop on a compiled ``evaluate(t, X, dX, P, W, mode)`` (a numba
    dispatcher of signature :data:`~blocksim.backends.numba.codegen.SIG_EVALUATE`, compiled
    once: the right-hand side into ``dX`` for mode 0, the ``ny`` outputs into ``W`` for mode
    1), for :func:`blocksim.backends.numba.rk45.integrate_rk45`."""
    fn, _ = prepare("rk45", SIG_RK45_LOOP)
    return bind(fn, addresses(evaluate), ny)


__all__ = ["F_GUARDS", "F_HIT", "F_OUTPUTS", "F_RHS", "SIG_INTEGRATE", "SIG_RHS_FINITE",
           "SIG_RK45_LOOP", "addresses", "bind", "bind_rk45", "compile_ahead", "is_cached",
           "loop_name", "loop_signature", "loops_module", "loops_source", "needed", "prepare",
           "signature_of"]
