"""Source of the compiled module: the right-hand side, logging outputs, RK4/Euler and RK45 loops.

The module compiles the model's execution plan (:mod:`blocksim.plan`: the same steps every
backend compiles), written for numba instead of CPython:

* kernels get borrowed views (:func:`blocksim.backends.numba.intrinsics.view`) of X, P and W: no
  reference counting, and lengths known at compile time;
* every signal lives in one float64 work array ``W``: the outputs ``Y`` first (``W[:NY]``),
  then a zero region (inputs of calls that read none), then one gather buffer per block whose
  inputs are not already contiguous in ``Y``, then scratch space for blocks evaluated in two
  groups. Gathers are element copies into those buffers; a contiguous input is passed as a
  view of ``Y``. Nothing is allocated per evaluation by the engine;
* a kernel that returns values is called and its result copied element by element (a tuple
  of known length costs nothing); an in-place kernel (``Block.outputs_into``) writes straight
  into its slice of ``Y`` or ``dX``;
* ``P`` is an argument, so ``set_param`` takes effect without recompiling.

The kernels themselves are not in the source: they are numba dispatchers of the blocks' own
functions (:mod:`blocksim.backends.numba.convert`), put into the module's namespace before it runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from blocksim.backends.numba.rk45 import rk45_source
from blocksim.backends.python import group_step
from blocksim.plan import DERIVATIVES, ExecutionPlan, Step, Store
from blocksim.plan.hybrid import GUARDS

#: Bumped when the generated code changes meaning (part of the cache key).
#: 2: the compiled RK45 loop (blocksim.backends.numba.rk45) is part of every module.
#: 3: rhs_finite compiled on first use; the RK45 loop's helpers inlined.
#: 4: large right-hand sides and outputs split into part functions (CHUNK_LINES); small
#:    kernels inlined by LLVM (forceinline), not at numba's IR level.
CODEGEN_VERSION = 4

#: Generated lines per function. numba types and LLVM optimises each function as a whole, at a
#: cost that grows faster than its size (the 100-block chain's single right-hand side took
#: 38 s, the 1000-block one exhausted 24 GB), so a larger rhs or outputs becomes a sequence of
#: part functions of about this many lines, called in order: compile time and memory then
#: grow linearly with the diagram. Every signal already lives in W, so nothing is passed
#: between parts; one call per part costs nanoseconds. Smaller diagrams keep one function.
CHUNK_LINES = 400

#: Generated lines of a right-hand side small enough to be inlined into the loops that call
#: it (numba's ``forceinline``: LLVM's alwaysinline). A call passes each of its four arrays
#: as seven values, most on the stack, and the loop cannot keep anything in registers
#: across it: for a small diagram that glue is a noticeable part of an evaluation (the
#: td-ndo loop's RK4 run 0.72 s -> 0.63 s per 300 s, the same numbers bit for bit). The
#: loops then hold one copy per call site, so a large rhs stays a call: its compile time
#: would grow and its glue is a small part of its cost.
INLINE_RHS_LINES = 200

# Explicit signatures: rhs and outputs are compiled (or loaded from the cache) when the module
# is imported, the loops and rhs_finite when a run first needs them (FastPlan.prepare_*), with
# exactly these types, so no call during a run compiles anything. Each function that calls
# rhs or outputs links and compiles their whole code again (numba links callees into every
# caller's module), so functions nobody runs are not compiled at all.
SIG_RHS = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_RHS_FINITE = "boolean(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_OUTPUTS = "void(float64, float64[::1], float64[::1], float64[::1])"
SIG_HIT = "void(float64, float64[::1], float64[::1], float64[::1], int64[::1])"
SIG_GUARDS = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_INTEGRATE = ("int64(float64[::1], float64[::1], boolean[::1], int64, int64, boolean, "
                 "float64[::1], float64[::1], float64[::1], float64[:, ::1], int64[::1], "
                 "float64[::1], float64[:, ::1], float64[:, ::1], int64[::1])")
#: The fixed-step loop of a plan with sample rates: also the hit row of every grid point
#: (-1: none) and the due flags of every hit (blocksim.run.hits).
SIG_INTEGRATE_HYBRID = SIG_INTEGRATE[:-1] + ", int64[::1], int64[:, ::1])"
#: ... and of a plan with guards: each guard's side and level (updated in place), direction,
#: and a buffer for the guards' values (blocksim.run.events).
GUARD_ARGS = ", float64[::1], float64[::1], float64[::1], float64[::1])"


def loop_signature(hybrid: bool, guards: bool) -> str:
    """The fixed-step loop's signature for a plan with or without rates and guards."""
    sig = SIG_INTEGRATE_HYBRID if hybrid else SIG_INTEGRATE
    return sig[:-1] + GUARD_ARGS if guards else sig


@dataclass
class KernelRef:
    """One kernel the generated code calls."""

    name: str  # its name in the generated module
    fn: Any  # the Python function
    leaf: int  # the first leaf that uses it
    kind: str  # "outputs", "outputs_into", "derivatives", "derivatives_into"
    into: bool


@dataclass
class Generated:
    """The generated source and what it needs."""

    source: str
    kernels: dict[str, KernelRef]
    n_work: int
    # line number (1-based) of each generated call statement -> leaf index
    line_leaf: dict[int, int] = field(default_factory=dict)


_LOOP = '''

@njit(cache=True)
def rhs_finite(t, X, dX, P, W):
    """rhs, then whether X and dX are all finite (for the adaptive solvers)."""
    rhs(t, X, dX, P, W)
    for m in range(X.shape[0]):
        if not (math.isfinite(X[m]) and math.isfinite(dX[m])):
            return False
    return True


@njit(cache=True)
def integrate(grid, t_hi_of, log_mask, i0, i1, rk4, X, P, W, K, keep, TLOG, XLOG, YLOG, ST):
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
        rhs(t, X, k1, P, W)
        if log_mask[i]:
            outputs(t, X, P, W)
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
            rhs(th, xs, k2, P, W)
            for m in range(n):
                xs[m] = k2[m] * hh + X[m]
            rhs(th, xs, k3, P, W)
            for m in range(n):
                xs[m] = k3[m] * h + X[m]
            rhs(t_hi, xs, k4, P, W)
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


def generate(plan: ExecutionPlan, name: str) -> Generated:
    """Write the compiled module of the execution plan ``plan`` of diagram ``name``."""
    lay = plan.layout
    ny = lay.n_outputs
    kernels: dict[str, KernelRef] = {}
    by_id: dict[int, str] = {}

    def kernel_name(step: Step) -> str:
        fn = step.kernel
        kname = by_id.get(id(fn))
        if kname is None:
            kname = f"_k{len(kernels)}"
            by_id[id(fn)] = kname
            kind = step.kind + ("_into" if step.into else "")
            kernels[kname] = KernelRef(kname, fn, step.leaf, kind, step.into)
        return kname

    # -- work array layout ----------------------------------------------------------------
    n_work = ny
    zero_at = n_work
    n_work += max((s.u.size for s in plan.output_steps), default=0)
    gather_at: dict[int, int] = {}
    for li in range(len(lay.blocks)):
        idx = lay.gather[li]
        if idx.size and not _contiguous(idx):
            gather_at[li] = n_work
            n_work += idx.size
    scratch_at: dict[int, int] = {}

    def u_arg(step: Step, lines: list[str]) -> str:
        idx = step.u
        if idx.size == 0:
            return "_view(W, 0, 0)"
        if not step.reads:
            # This call's outputs read no input (declared and checked by blocksim.testing):
            # zeros, as on the plain path, since the inputs may not be computed yet.
            return f"_view(W, {zero_at}, {zero_at + idx.size})"
        a = step.u_contiguous
        if a is not None:
            return f"_view(W, {a}, {a + idx.size})"
        g = gather_at[step.leaf]
        for j, src in enumerate(idx):
            lines.append(f"    W[{g + j}] = W[{int(src)}]")
        return f"_view(W, {g}, {g + idx.size})"

    def copy_result(lines: list[str], target: str, lo: int, src: str, start: int, n: int,
                    total: int) -> None:
        # A list or array result of the wrong length would be read past its end (numba does
        # not check bounds): check it; for a tuple the check is decided at compile time.
        lines.append(f"    if len({src}) != {total}:")
        lines.append("        raise LayoutError()")
        for j in range(n):
            lines.append(f"    {target}[{lo + j}] = {src}[{start + j}]")

    def step_lines(step: Step) -> list[str]:
        nonlocal n_work
        derivative = step.kind == DERIVATIVES
        what = "derivatives" if derivative else ", ".join(step.ports)
        lines = [f"    # {step.label} ({step.block.type_name}) -> {what}"]
        args = (f"t, _view(X, {step.x.start}, {step.x.stop}), {u_arg(step, lines)}, "
                f"_view(P, {step.p.start}, {step.p.stop})")
        target = "dX" if derivative else ("G" if step.kind == GUARDS else "W")
        kname = kernel_name(step)
        n = step.n_values
        if step.into:
            if step.whole:
                lines.append(f"    {kname}({args}, _view({target}, {step.dst}, "
                             f"{step.dst + n}))")
                return lines
            if step.leaf not in scratch_at:
                scratch_at[step.leaf] = n_work
                n_work += n
            s = scratch_at[step.leaf]
            lines.append(f"    {kname}({args}, _view(W, {s}, {s + n}))")
            for st in step.stores:
                for j in range(st.size):
                    lines.append(f"    W[{st.dst + j}] = W[{s + st.src + j}]")
            return lines
        lines.append(f"    _r = {kname}({args})")
        if step.whole:
            copy_result(lines, target, step.dst, "_r", 0, n, n)
            return lines
        lines.append(f"    if len(_r) != {n}:")
        lines.append("        raise LayoutError()")
        for st in step.stores:
            for e in range(st.size):
                lines.append(f"    W[{st.dst + e}] = _r[{st.src + e}]")
        return lines

    per_call = [step_lines(s) for s in plan.output_steps]
    per_state = [step_lines(s) for s in plan.derivative_steps]
    hit_items: list[tuple[list[str], int]] = []
    if plan.hybrid:
        hit_items = _hit_items(plan, per_call, step_lines, n_work)
        n_work += lay.n_states  # the new states of an update, before they are written
    guard_items = [(step_lines(g.step), g.step.leaf) for g in plan.guards]

    head = [
        # The diagram's name stays out of the source: the compile cache is keyed by the
        # source, and a renamed (or copied) diagram of the same structure reuses its module.
        '"""blocksim fast path of a diagram (generated by blocksim.backends.numba; do not edit).',
        "",
        "The kernels (_k0, _k1, ...), _view and LayoutError are put into this module's",
        'namespace by blocksim.backends.numba before it runs."""',
        "",
        "import math",
        "",
        "import numpy as np",
        "from numba import njit",
        "",
        f"NY = {ny}",
        f"NW = {n_work}",
        "",
    ]
    src: list[str] = list(head)
    line_leaf: dict[int, int] = {}

    def emit(chunk: list[str], li: int) -> None:
        for line in chunk:
            src.append(line)
            line_leaf[len(src)] = li

    def function(fname: str, sig: str, args: str, doc: str,
                 items: list[tuple[list[str], int]], inline_lines: int = 0) -> None:
        # One function, or for a large diagram a sequence of part functions called in order
        # (see CHUNK_LINES): numba and LLVM then compile pieces of bounded size. A function
        # of at most inline_lines lines is inlined into its callers (INLINE_RHS_LINES).
        groups: list[list[tuple[list[str], int]]] = [[]]
        size = 0
        for item in items:
            if groups[-1] and size + len(item[0]) > CHUNK_LINES:
                groups.append([])
                size = 0
            groups[-1].append(item)
            size += len(item[0])
        inline = ", forceinline=True" if len(groups) == 1 and size <= inline_lines else ""
        if len(groups) > 1:
            for g, group in enumerate(groups):
                src.extend(["", "", f'@njit("{sig}", cache=True)', f"def {fname}_{g}({args}):",
                            f'    """Part {g} of {fname}."""'])
                for lines, li in group:
                    emit(lines, li)
                src.append("    return")
        src.extend(["", "", f'@njit("{sig}", cache=True{inline})', f"def {fname}({args}):",
                    f'    """{doc}"""'])
        if len(groups) > 1:
            src.extend(f"    {fname}_{g}({args})" for g in range(len(groups)))
        else:
            for lines, li in groups[0]:
                emit(lines, li)
        src.append("    return")

    steps = plan.output_steps
    function("rhs", SIG_RHS, "t, X, dX, P, W",
             "dX = x'(t, X): the calls that reach a state derivative, then the derivatives.",
             [(per_call[k], steps[k].leaf) for k in range(len(steps)) if steps[k].in_rhs]
             + [(lines, s.leaf) for lines, s in zip(per_state, plan.derivative_steps,
                                                    strict=True)], INLINE_RHS_LINES)
    function("outputs", SIG_OUTPUTS, "t, X, P, W", "Every output into W[:NY] (for logging).",
             [(per_call[k], steps[k].leaf) for k in range(len(steps))])
    loop = _LOOP
    for g, grp in enumerate(plan.groups):
        function(f"grp{g}", SIG_RHS, "t, X, dX, P, W",
                 f"The derivatives of the sampled group {grp.name!r} (its outputs live).",
                 [(step_lines(st), st.leaf) for st in grp.output_steps]
                 + [(step_lines(st), st.leaf) for st in grp.derivative_steps])
    if plan.hybrid:
        function("hit", SIG_HIT, "t, X, P, W, D",
                 "One sample hit at t on X in place (blocksim.plan.hybrid; D: due flags).",
                 hit_items)
        loop = hybrid_loop(_LOOP)
    if plan.n_guards:
        loop = guard_loop(loop, plan.hybrid)
        function("guards", SIG_GUARDS, "t, X, P, W, G",
                 "Every output into W[:NY], then the guards into G.",
                 [(per_call[k], steps[k].leaf) for k in range(len(steps))] + guard_items)
    source = "\n".join(src) + "\n" + loop + rk45_source()
    return Generated(source, kernels, n_work, line_leaf)


def _hit_items(plan: ExecutionPlan, per_call: list[list[str]], step_lines: Any,
               xn_at: int) -> list[tuple[list[str], int]]:
    """The body of ``hit``: the hit steps (live for the due rates, held otherwise, latched),
    then the updates of the due rates into ``W[xn_at:]``, then written to ``X``."""
    items: list[tuple[list[str], int]] = []
    for h in plan.hit_steps:
        k = h.step.index
        if h.rate < 0:
            items.append((per_call[k], h.step.leaf))
            continue
        lines = [f"    if D[{h.rate}] != 0:"]
        lines += ["    " + ln for ln in step_lines(h.step)]
        for la in h.latch:
            lines += [f"        X[{la.dst + j}] = W[{la.src + j}]" for j in range(la.size)]
        lines.append("    else:")
        lines += ["    " + ln for ln in per_call[k]]
        items.append((lines, h.step.leaf))
    for up in plan.update_steps:
        shifted = replace(up, stores=tuple(Store(xn_at + st.dst, st.src, st.size)
                                           for st in up.stores))
        lines = [f"    if D[{up.rate}] == 1:"] + ["    " + ln for ln in step_lines(shifted)]
        items.append((lines, up.leaf))
    for g, grp in enumerate(plan.groups):
        lines = [f"    if D[{grp.rate}] == 1:"]
        lines += ["        " + ln
                  for ln in group_step(g, grp, "np.zeros(X.shape[0])", ", P, W")]
        items.append((lines, grp.derivative_steps[0].leaf))
    for up in plan.update_steps:
        a = up.x.start
        lines = [f"    if D[{up.rate}] == 1:"]
        lines += [f"        X[{a + j}] = W[{xn_at + a + j}]" for j in range(up.n_values)]
        items.append((lines, up.leaf))
    for g, grp in enumerate(plan.groups):
        lines = [f"    if D[{grp.rate}] == 1:"]
        for sl in grp.states:
            lines += [f"        X[{j}] = GN{g}[{j}]" for j in range(sl.start, sl.stop)]
        items.append((lines, grp.derivative_steps[0].leaf))
    return items


def hybrid_loop(loop: str) -> str:
    """The fixed-step loop calling ``hit`` at the grid points ``HR`` flags (status 3: the
    state is not finite after the hit of step ``ST[0]``; ``ST[2]`` is 1 inside a hit)."""
    head = "def integrate(grid, t_hi_of, log_mask, i0, i1, rk4, X, P, W, K, keep, TLOG, XLOG, "
    assert head in loop
    out = loop.replace(head + "YLOG, ST):", head + "YLOG, ST, HR, DUE):", 1)
    anchor = "        t_hi = t_hi_of[i]\n"
    body = ("        if HR[i] >= 0:\n"
            "            for m in range(n):\n"
            "                xs[m] = X[m]\n"
            "            ST[2] = 1\n"
            "            hit(t, X, P, W, DUE[HR[i]])\n"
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
        out = out.replace(anchor, anchor + "            guards(t, X, P, W, G)\n"
                          + _SIDES.format(i="            "), 1)
    anchor = ("            if not math.isfinite(X[m]):\n"
              "                return 2\n    ST[0] = i1\n")
    assert anchor in out
    check = ("        guards(grid[i + 1], X, P, W, G)\n"
             "        for q in range(G.shape[0]):\n"
             "            s = SIDE[q]\n"
             "            if s != 0.0 and s * (G[q] - LEVEL[q]) <= 0.0 and (\n"
             "                    DIRS[q] == 0.0 or DIRS[q] == -s):\n"
             "                ST[0] = i\n"
             "                return 4\n" + _SIDES.format(i="        "))
    head = anchor[:-len("    ST[0] = i1\n")]
    return out.replace(anchor, head + check + "    ST[0] = i1\n", 1)


def _contiguous(idx: np.ndarray) -> bool:
    a = int(idx[0])
    return bool(np.array_equal(idx, np.arange(a, a + idx.size)))
