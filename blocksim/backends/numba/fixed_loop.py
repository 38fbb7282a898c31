"""The fixed-step loop's source (RK4/Euler, with its sample-hit and guard variants), as text.

:mod:`blocksim.backends.numba.loops` compiles it once per machine, calling a diagram's
functions by address; :mod:`blocksim.backends.numba.codegen` puts a copy calling them by name
into the module of a diagram whose small right-hand side it inlines (:func:`local_loop`).
"""

from __future__ import annotations

LOOP_SOURCE = '''

@njit(cache=True, nogil=True)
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


#: The module-local loop's name (see :func:`local_loop`).
LOCAL_LOOP = "integrate_local"


def local_loop(hybrid: bool, guards: bool) -> str:
    """The fixed-step loop for a plan with or without rates and guards, as source for a
    generated module whose small ``evaluate`` it inlines: the shared loop's text, calling
    the module's functions by name instead of by address (same arguments, same numbers)."""
    loop = hybrid_loop(LOOP_SOURCE) if hybrid else LOOP_SOURCE
    if guards:
        loop = guard_loop(loop, hybrid)
    for ptr, direct in (("call_evaluate(F[0], ", "evaluate("),
                        ("call_evaluate(F[1], ", "evaluate("), ("call_hit(F[2], ", "hit("),
                        ("call_guards(F[3], ", "guards(")):
        loop = loop.replace(ptr, direct)
    # NY: the module's constant (the argument is ignored), so its loops unroll
    return loop.replace("def integrate(F, NY, ", f"def {LOCAL_LOOP}(F, _NY, ", 1)


__all__ = ["LOCAL_LOOP", "LOOP_SOURCE", "guard_loop", "hybrid_loop", "local_loop", "loop_name"]
