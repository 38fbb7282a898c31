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
from blocksim.backends.numba.fixed_loop import (
    LOCAL_LOOP,
    LOOP_SOURCE,
    guard_loop,
    hybrid_loop,
    local_loop,
    loop_name,
)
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

def loop_signature(hybrid: bool, guards: bool) -> str:
    """The fixed-step loop's signature for a plan with or without rates and guards."""
    sig = SIG_INTEGRATE_HYBRID if hybrid else SIG_INTEGRATE
    return sig[:-1] + GUARD_ARGS if guards else sig


def loops_source() -> str:
    """The loop module's source: ``rhs_finite``, the four fixed-step variants, ``rk45``."""
    parts = [_HEAD]
    for hybrid in (False, True):
        for guards in (False, True):
            loop = hybrid_loop(LOOP_SOURCE) if hybrid else LOOP_SOURCE
            if guards:
                loop = guard_loop(loop, hybrid)
            parts.append(loop.replace("def integrate(", f"def {loop_name(hybrid, guards)}(", 1))
    parts.append(rk45_source())
    return "\n".join(parts)


#: Serialises compiling the module's functions in this process.
_lock = threading.Lock()


def loops_module() -> Any:
    """The loop module (written to the cache directory and imported once per process; its
    functions compile, or load from numba's cache, when :func:`prepare` first asks)."""
    return cache.shared_module("loops", loops_source)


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


__all__ = ["F_GUARDS", "F_HIT", "F_OUTPUTS", "F_RHS", "LOCAL_LOOP", "SIG_INTEGRATE",
           "SIG_RHS_FINITE", "SIG_RK45_LOOP", "addresses", "bind", "bind_rk45", "compile_ahead",
           "is_cached", "local_loop", "loop_name", "loop_signature", "loops_module",
           "loops_source", "needed", "prepare", "signature_of"]
