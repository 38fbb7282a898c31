"""Source of the compiled module: the right-hand side, logging outputs, hits and guards.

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

from blocksim.backends.numba.fixed_loop import local_loop
from blocksim.backends.python import group_step
from blocksim.plan import DERIVATIVES, ExecutionPlan, Step, Store
from blocksim.plan.hybrid import GUARDS

#: Bumped when the generated code changes meaning (part of the cache key).
#: 2: the compiled RK45 loop (blocksim.backends.numba.rk45) is part of every module.
#: 3: rhs_finite compiled on first use; the RK45 loop's helpers inlined.
#: 4: large right-hand sides and outputs split into part functions (CHUNK_LINES); small
#:    kernels inlined by LLVM (forceinline), not at numba's IR level.
#: 5: the loops are not part of the module: compiled once per machine, they call its
#:    functions by address (blocksim.backends.numba.loops).
#: 6: one function, evaluate(..., mode), for the right-hand side and the outputs; a small
#:    one inlined into the module's own fixed-step loop.
CODEGEN_VERSION = 6

#: Generated lines per function. numba types and LLVM optimises each function as a whole, at a
#: cost that grows faster than its size (the 100-block chain's single right-hand side took
#: 38 s, the 1000-block one exhausted 24 GB), so a larger rhs or outputs becomes a sequence of
#: part functions of about this many lines, called in order: compile time and memory then
#: grow linearly with the diagram. Every signal already lives in W, so nothing is passed
#: between parts; one call per part costs nanoseconds. Smaller diagrams keep one function.
CHUNK_LINES = 400

#: Generated lines of a right-hand side small enough to be inlined into a fixed-step loop of
#: the module's own (``integrate_local``, numba's ``forceinline``: LLVM's alwaysinline),
#: instead of the shared loop's call through a pointer. A call passes each of its four arrays
#: as seven values, most on the stack, and the loop cannot keep anything in registers
#: across it: for a small diagram that glue is a noticeable part of an evaluation (the
#: td-ndo loop's RK4 run: 1.5-1.7x the numba floor through the pointer, 1.3-1.4x inlined,
#: the same numbers bit for bit). Such a loop compiles in about a second; the RK45 loop,
#: which takes several, stays shared.
INLINE_RHS_LINES = 200

# Explicit signatures: the module's functions are compiled (or loaded from the cache) when it
# is imported, with exactly these types, so no call during a run compiles anything, and the
# shared loops (blocksim.backends.numba.loops) can call them by address.
SIG_RHS = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1])"
#: ``evaluate(t, X, dX, P, W, mode)``: the right-hand side (mode 0) or the outputs (mode 1).
SIG_EVALUATE = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1], int64)"
SIG_HIT = "void(float64, float64[::1], float64[::1], float64[::1], int64[::1])"
SIG_GUARDS = "void(float64, float64[::1], float64[::1], float64[::1], float64[::1])"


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
                 items: list[tuple[list[str], int]], inline_lines: int = 0) -> bool:
        # One function, or for a large diagram a sequence of part functions called in order
        # (see CHUNK_LINES): numba and LLVM then compile pieces of bounded size. A function
        # of at most inline_lines lines is inlined into its callers; returns whether.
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
                src.extend(["", "", f'@njit("{sig}", cache=True)', f"def {fname}_{g}({args}):",
                            f'    """Part {g} of {fname}."""'])
                for lines, li in group:
                    emit(lines, li)
                src.append("    return")
        inline = len(groups) == 1 and size <= inline_lines
        src.extend(["", "", f'@njit("{sig}", cache=True{", forceinline=True" if inline else ""})',
                    f"def {fname}({args}):", f'    """{doc}"""'])
        if len(groups) > 1:
            src.extend(f"    {fname}_{g}({args})" for g in range(len(groups)))
        else:
            for lines, li in groups[0]:
                emit(lines, li)
        src.append("    return")
        return inline

    steps = plan.output_steps
    # One body for both: the output calls in order (those the derivatives do not need only
    # for outputs), then the derivatives (only for the right-hand side). Each mode runs the
    # calls the separate functions ran, in the same order; each call site is compiled once.
    items = [(per_call[k] if steps[k].in_rhs else _when("mode != 0", per_call[k]),
              steps[k].leaf) for k in range(len(steps))]
    items += [(_when("mode == 0", lines), s.leaf)
              for lines, s in zip(per_state, plan.derivative_steps, strict=True)]
    local = function("evaluate", SIG_EVALUATE, "t, X, dX, P, W, mode",
                     "mode 0: dX = x'(t, X) (the calls that reach a state derivative, then "
                     "the derivatives); mode 1: every output into W[:NY] (dX unused).", items,
                     INLINE_RHS_LINES)
    src.extend(_ENTRY_POINTS)
    for g, grp in enumerate(plan.groups):
        function(f"grp{g}", SIG_RHS, "t, X, dX, P, W",
                 f"The derivatives of the sampled group {grp.name!r} (its outputs live).",
                 [(step_lines(st), st.leaf) for st in grp.output_steps]
                 + [(step_lines(st), st.leaf) for st in grp.derivative_steps])
    if plan.hybrid:
        function("hit", SIG_HIT, "t, X, P, W, D",
                 "One sample hit at t on X in place (blocksim.plan.hybrid; D: due flags).",
                 hit_items)
    if plan.n_guards:
        function("guards", SIG_GUARDS, "t, X, P, W, G",
                 "Every output into W[:NY], then the guards into G.",
                 [(per_call[k], steps[k].leaf) for k in range(len(steps))] + guard_items)
    source = "\n".join(src) + "\n"
    if local:  # a small right-hand side: its own fixed-step loop, with evaluate inlined
        source += local_loop(plan.hybrid, bool(plan.n_guards))
    return Generated(source, kernels, n_work, line_leaf)


def _when(condition: str, lines: list[str]) -> list[str]:
    """``lines`` (one call's statements) run only if ``condition`` holds."""
    return [f"    if {condition}:"] + ["    " + ln for ln in lines]


#: The right-hand side and the outputs as functions of their own, for numba code that calls
#: them (compiled on such a first use only: the engine and the loops call ``evaluate``).
_ENTRY_POINTS = [
    "", "", "@njit(cache=True)", "def rhs(t, X, dX, P, W):",
    '    """dX = x\'(t, X)."""', "    evaluate(t, X, dX, P, W, 0)",
    "", "", "@njit(cache=True)", "def outputs(t, X, P, W):",
    '    """Every output into W[:NY]."""', "    evaluate(t, X, X, P, W, 1)",
]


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


def _contiguous(idx: np.ndarray) -> bool:
    a = int(idx[0])
    return bool(np.array_equal(idx, np.arange(a, a + idx.size)))
