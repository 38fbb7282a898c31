"""Source of the compiled module: the right-hand side, logging outputs, RK4/Euler and RK45 loops.

The plan is the plain path's (:class:`blocksim.compile.CompiledModel`: the same schedule, the
same gather indices, the same kernels), written for numba instead of CPython:

* kernels get borrowed views (:func:`blocksim.fast.intrinsics.view`) of X, P and W: no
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
functions (:mod:`blocksim.fast.convert`), put into the module's namespace before it runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .rk45 import rk45_source

#: Bumped when the generated code changes meaning (part of the cache key).
#: 2: the compiled RK45 loop (blocksim.fast.rk45) is part of every module.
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

# Explicit signatures: rhs and outputs are compiled (or loaded from the cache) when the module
# is imported, the loops and rhs_finite when a run first needs them (FastPlan.prepare_*), with
# exactly these types, so no call during a run compiles anything. Each function that calls
# rhs or outputs links and compiles their whole code again (numba links callees into every
# caller's module), so functions nobody runs are not compiled at all.
SIG_RHS = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_RHS_FINITE = "boolean(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
SIG_OUTPUTS = "void(float64, float64[::1], float64[::1], float64[::1])"
SIG_INTEGRATE = ("int64(float64[::1], float64[::1], boolean[::1], int64, int64, boolean, "
                 "float64[::1], float64[::1], float64[::1], float64[:, ::1], int64[::1], "
                 "float64[::1], float64[:, ::1], float64[:, ::1], int64[::1])")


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
    """Steps i0 .. i1-1 of a fixed-step run; the arithmetic of blocksim.solvers.integrate_fixed.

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


def generate(model: Any) -> Generated:
    """Write the compiled module of ``model`` (a :class:`~blocksim.compile.CompiledModel`)."""
    blocks, calls = model.blocks, model.calls
    ny = model.n_outputs
    kernels: dict[str, KernelRef] = {}
    by_id: dict[int, str] = {}

    def kernel_name(fn: Any, li: int, kind: str, into: bool) -> str:
        name = by_id.get(id(fn))
        if name is None:
            name = f"_k{len(kernels)}"
            by_id[id(fn)] = name
            kernels[name] = KernelRef(name, fn, li, kind, into)
        return name

    # -- work array layout ----------------------------------------------------------------
    n_work = ny
    zero_at = n_work
    n_zero = max((model.gather[c.leaf].size for c in calls), default=0)
    n_work += n_zero
    gather_at: dict[int, int] = {}
    for li in range(len(blocks)):
        idx = model.gather[li]
        if idx.size and not _contiguous(idx):
            gather_at[li] = n_work
            n_work += idx.size
    scratch_at: dict[int, int] = {}

    def x_arg(li: int) -> str:
        s = model.leaf_x[li]
        return f"_view(X, {s.start}, {s.stop})"

    def p_arg(li: int) -> str:
        s = model.leaf_p[li]
        return f"_view(P, {s.start}, {s.stop})"

    def u_arg(li: int, reads: bool, lines: list[str]) -> str:
        idx = model.gather[li]
        if idx.size == 0:
            return "_view(W, 0, 0)"
        if not reads:
            # This call's outputs read no input (declared and checked by blocksim.testing):
            # zeros, as on the plain path, since the inputs may not be computed yet.
            return f"_view(W, {zero_at}, {zero_at + idx.size})"
        if _contiguous(idx):
            a = int(idx[0])
            return f"_view(W, {a}, {a + idx.size})"
        g = gather_at[li]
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

    def call_lines(k: int) -> list[str]:
        nonlocal n_work
        call = calls[k]
        li = call.leaf
        blk = blocks[li]
        full = tuple(blk.output_ports)
        reads = any(blk.reads(p) for p in call.ports)
        fn, is_into, subset = model.output_kernel(call)
        into = fn if is_into else None
        base = model.leaf_out[li].start
        n_out = model.leaf_out[li].stop - base
        lines = [f"    # {model.leaves[li]} ({blk.type_name}) -> {', '.join(call.ports)}"]
        args = f"t, {x_arg(li)}, {u_arg(li, reads, lines)}, {p_arg(li)}"
        if into is not None:
            name = kernel_name(into, li, "outputs_into", True)
            if call.ports == full:
                lines.append(f"    {name}({args}, _view(W, {base}, {base + n_out}))")
            else:
                if li not in scratch_at:
                    scratch_at[li] = n_work
                    n_work += n_out
                s = scratch_at[li]
                lines.append(f"    {name}({args}, _view(W, {s}, {s + n_out}))")
                for p in call.ports:
                    o, m = model.out_offset[(li, p)], blk.output_ports[p].size
                    for j in range(m):
                        lines.append(f"    W[{o + j}] = W[{s + o - base + j}]")
            return lines
        name = kernel_name(fn, li, "outputs", False)
        lines.append(f"    _r = {name}({args})")
        if call.ports == full:
            copy_result(lines, "W", base, "_r", 0, n_out, n_out)
            return lines
        total = sum(blk.output_ports[p].size for p in call.ports) if subset else n_out
        lines.append(f"    if len(_r) != {total}:")
        lines.append("        raise LayoutError()")
        j = 0
        for p in call.ports:
            o, m = model.out_offset[(li, p)], blk.output_ports[p].size
            src = j if subset else o - base
            for e in range(m):
                lines.append(f"    W[{o + e}] = _r[{src + e}]")
            j += m
        return lines

    def derivative_lines(li: int) -> list[str]:
        blk = blocks[li]
        s = model.leaf_x[li]
        n = s.stop - s.start
        lines = [f"    # {model.leaves[li]} ({blk.type_name}) -> derivatives"]
        args = f"t, {x_arg(li)}, {u_arg(li, True, lines)}, {p_arg(li)}"
        into = model._der_into[li]
        if into is not None:
            name = kernel_name(into, li, "derivatives_into", True)
            lines.append(f"    {name}({args}, _view(dX, {s.start}, {s.stop}))")
        else:
            name = kernel_name(model._der_fns[li], li, "derivatives", False)
            lines.append(f"    _r = {name}({args})")
            copy_result(lines, "dX", s.start, "_r", 0, n, n)
        return lines

    needed = model._needed_for_derivatives()
    per_call = [call_lines(k) for k in range(len(calls))]
    per_state = [derivative_lines(li) for li in model.stateful]

    head = [
        f'"""blocksim fast path of diagram {model.name!r} (generated by blocksim.fast; do not '
        'edit).',
        "",
        "The kernels (_k0, _k1, ...), _view and LayoutError are put into this module's",
        'namespace by blocksim.fast before it runs."""',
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

    def function(name: str, sig: str, args: str, doc: str,
                 items: list[tuple[list[str], int]]) -> None:
        # One function, or for a large diagram a sequence of part functions called in order
        # (see CHUNK_LINES): numba and LLVM then compile pieces of bounded size.
        groups: list[list[tuple[list[str], int]]] = [[]]
        size = 0
        for item in items:
            if groups[-1] and size + len(item[0]) > CHUNK_LINES:
                groups.append([])
                size = 0
            groups[-1].append(item)
            size += len(item[0])
        if len(groups) > 1:
            for g, group in enumerate(groups):
                src.extend(["", "", f'@njit("{sig}", cache=True)', f"def {name}_{g}({args}):",
                            f'    """Part {g} of {name}."""'])
                for lines, li in group:
                    emit(lines, li)
                src.append("    return")
        src.extend(["", "", f'@njit("{sig}", cache=True)', f"def {name}({args}):",
                    f'    """{doc}"""'])
        if len(groups) > 1:
            src.extend(f"    {name}_{g}({args})" for g in range(len(groups)))
        else:
            for lines, li in groups[0]:
                emit(lines, li)
        src.append("    return")

    function("rhs", SIG_RHS, "t, X, dX, P, W",
             "dX = x'(t, X): the calls that reach a state derivative, then the derivatives.",
             [(per_call[k], calls[k].leaf) for k in sorted(needed)]
             + list(zip(per_state, model.stateful, strict=True)))
    function("outputs", SIG_OUTPUTS, "t, X, P, W", "Every output into W[:NY] (for logging).",
             [(per_call[k], calls[k].leaf) for k in range(len(calls))])
    source = "\n".join(src) + "\n" + _LOOP + rk45_source()
    return Generated(source, kernels, n_work, line_leaf)


def _contiguous(idx: np.ndarray) -> bool:
    a = int(idx[0])
    return bool(np.array_equal(idx, np.arange(a, a + idx.size)))
