"""The plain Python backend: one statement per step of the plan.

The generated code keeps every signal in one Python list ``YL`` while it runs and copies it
into the numpy buffer ``Y`` only when outputs are logged: list indexing and slicing cost a
fraction of numpy's per-call overhead on tiny arrays. Steps with scalar kernels
(:attr:`Block.scalar_kernel`) read lists of Python floats; the others get numpy arrays and
their results are turned back into lists. This is the reference every other backend is tested
against, and the one to read when debugging a block.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from blocksim.backends.generated import EMPTY, Buffer, GeneratedCode, LayoutError, ParamRef, as_list
from blocksim.plan import ExecutionPlan, Step, Store


def generate_python(plan: ExecutionPlan, name: str) -> GeneratedCode:
    """Write and compile the one-call-per-step plan of ``plan``."""
    lay = plan.layout
    ny = lay.n_outputs
    static: dict[str, Any] = {"EMPTY": EMPTY, "EMPTY_L": (), "array": np.array, "tl": as_list,
                              "NY": ny, "NX": lay.n_states, "empty": np.empty, "zeros": np.zeros,
                              "tolist": np.ndarray.tolist, "LayoutError": LayoutError}
    buffers: dict[str, Buffer] = {"YL": Buffer(ny, True), "dL": Buffer(lay.n_states, True)}
    params: dict[str, ParamRef] = {}

    def u_expr(step: Step) -> str:
        idx = step.u
        if idx.size == 0:
            return "EMPTY_L" if step.scalar else "EMPTY"
        li = step.leaf
        if not step.reads:
            buffers[f"Z{li}"] = Buffer(idx.size, step.scalar)
            return f"Z{li}"
        a = step.u_contiguous
        src = (f"YL[{a}:{a + idx.size}]" if a is not None
               else "[" + ", ".join(f"YL[{int(i)}]" for i in idx) + "]")
        return src if step.scalar else f"array({src})"

    def x_expr(step: Step) -> str:
        s = step.x
        if s.stop == s.start:
            return "EMPTY_L" if step.scalar else "EMPTY"
        return f"{'XL' if step.scalar else 'X'}[{s.start}:{s.stop}]"

    def p_expr(step: Step) -> str:
        name = f"PL{step.leaf}" if step.scalar else f"P{step.leaf}"
        params[name] = ParamRef(step.p, step.scalar)
        return name

    def store(target: str, lo: int, n: int, expr: str, scalar: bool) -> str:
        if n == 1:
            v = f"{expr}[0]" if scalar else f"float({expr}[0])"
            return f"    {target}[{lo}] = {v}"
        v = expr if scalar else f"tl({expr})"
        return f"    {target}[{lo}:{lo + n}] = {v}"

    def step_lines(step: Step, fname: str, target: str, buf: str) -> list[str]:
        static[fname] = step.kernel
        args = f"t, {x_expr(step)}, {u_expr(step)}, {p_expr(step)}"
        lines = []
        if step.into:
            buffers[buf] = Buffer(step.n_values, step.scalar)
            lines.append(f"    {fname}({args}, {buf})")
            expr = buf
        else:
            expr = f"{fname}({args})"
        if step.whole:
            lines.append(store(target, step.dst, step.n_values, expr, step.scalar))
            return lines
        # Ports evaluated in groups: a subset kernel returns exactly these ports,
        # concatenated; the full kernel returns all of them and only these are kept.
        if not step.into:
            lines.append(f"    _o = {expr}")
            expr = "_o"
        for st in step.stores:
            lines.append(store(target, st.dst, st.size, f"{expr}[{st.src}:{st.src + st.size}]",
                               step.scalar)
                         .replace(f"{expr}[{st.src}:{st.src + st.size}][0]",
                                  f"{expr}[{st.src}]"))
        return lines

    out_lines: list[str] = []
    rhs_lines: list[str] = []
    for step in plan.output_steps:
        lines = step_lines(step, f"f{step.index}", "YL", f"B{step.leaf}")
        out_lines += lines
        if step.in_rhs:
            rhs_lines += lines
    der_lines: list[str] = []
    for step in plan.derivative_steps:
        der_lines += step_lines(step, f"g{step.index}", "dL", f"D{step.index}")
    uses_xl = any(s.scalar and s.x.stop > s.x.start for s in plan.derivative_steps)
    head = ["    XL = tolist(X)"] if uses_xl else []
    hybrid_src = hybrid_functions(plan, step_lines, buffers) if (
        plan.hybrid or plan.n_guards) else []
    # A kernel returning the wrong number of values would resize the list and shift every
    # signal after it: one length check per evaluation catches that (then fault location
    # names the block).
    check = ["    if len(YL) != NY:", "        raise LayoutError()"]
    src = ["def outputs(t, X):", *head, *out_lines, *check, "    Y[:] = YL", "    return Y",
           "", "def rhs(t, X, dX):", *head, *rhs_lines, *der_lines, *check,
           "    if len(dL) != len(dX):", "        raise LayoutError()",
           "    dX[:] = dL", "    return dX", "",
           "def rhs_new(t, X):", "    return rhs(t, X, empty(NX))", "", *hybrid_src]
    return GeneratedCode("\n".join(src), f"<blocksim plan of {name!r}>", static, buffers, params,
                         ny, info={"inlined_blocks": []})


def hybrid_functions(plan: ExecutionPlan, step_lines: Any, buffers: dict[str, Buffer]
                     ) -> list[str]:
    """Source of ``hit(t, X, due)`` and ``guards(t, X, G)`` (see :mod:`blocksim.plan.hybrid`).

    ``due[r]``: 0 rate ``r`` is not due, 1 due (live outputs, then updates), 2 live outputs
    only (the held outputs' initial values at ``t_start``). ``step_lines(step, fname, target,
    buf)`` is the generator's one-step writer.
    """
    ny = plan.layout.n_outputs
    lines = ["def hit(t, X, due):", "    XL = tolist(X)"]
    for h in plan.hit_steps:
        step = h.step
        if h.rate < 0:
            lines += step_lines(step, f"f{step.index}", "YL", f"B{step.leaf}")
            continue
        lines.append(f"    if due[{h.rate}]:")
        lines += ["    " + ln for ln in step_lines(step, f"h{step.index}", "YL",
                                                   f"B{step.leaf}")]
        for la in h.latch:
            lines.append(f"        X[{la.dst}:{la.dst + la.size}] = YL[{la.src}:"
                         f"{la.src + la.size}]")
        lines.append("    else:")
        lines += ["    " + ln for ln in step_lines(h.held, f"f{step.index}", "YL",
                                                   f"B{step.leaf}")]
    lines += [f"    if len(YL) != {ny}:", "        raise LayoutError()"]
    for up in plan.update_steps:
        i, n = up.index, up.n_values
        buffers[f"XN{i}"] = Buffer(n, True)
        lines.append(f"    if due[{up.rate}] == 1:")
        local = replace(up, stores=(Store(0, 0, n),))
        lines += ["    " + ln for ln in step_lines(local, f"u{i}", f"XN{i}", f"N{i}")]
        lines += [f"        if len(XN{i}) != {n}:", "            raise LayoutError()"]
    pre: list[str] = []
    for g, grp in enumerate(plan.groups):
        pre += group_function(g, grp, step_lines)
        lines += [f"    if due[{grp.rate}] == 1:"] + ["        " + ln
                                                     for ln in group_step(g, grp, "zeros(NX)")]
    for up in plan.update_steps:
        i, a = up.index, up.x.start
        lines += [f"    if due[{up.rate}] == 1:", f"        X[{a}:{a + up.n_values}] = XN{i}"]
    for g, grp in enumerate(plan.groups):
        lines.append(f"    if due[{grp.rate}] == 1:")
        lines += [f"        X[{sl.start}:{sl.stop}] = GN{g}[{sl.start}:{sl.stop}]"
                  for sl in grp.states]
    lines += ["    return X", ""]
    lines = pre + lines
    if plan.n_guards:
        buffers["GL"] = Buffer(plan.n_guards, True)
        lines += ["def guards(t, X, G):", "    XL = tolist(X)"]
        for step in plan.output_steps:
            lines += step_lines(step, f"f{step.index}", "YL", f"B{step.leaf}")
        for g in plan.guards:
            gs = g.step
            lines += step_lines(gs, f"q{gs.index}", "GL", f"Q{gs.index}")
        lines += ["    G[:] = GL", "    return G", ""]
    return lines


def group_function(g: int, grp: Any, step_lines: Any) -> list[str]:
    """Source of ``grp{g}(t, X, dX)``: the sampled group's derivatives with its outputs
    re-evaluated (live) on the stage state ``X``; the other signals keep their values."""
    lines = [f"def grp{g}(t, X, dX):", "    XL = tolist(X)"]
    for step in grp.output_steps:
        lines += step_lines(step, f"h{step.index}", "YL", f"B{step.leaf}")
    for i, step in enumerate(grp.derivative_steps):
        lines += step_lines(step, f"gq{g}_{i}", "dL", f"DQ{g}_{i}")
    lines += [f"    dX[{sl.start}:{sl.stop}] = dL[{sl.start}:{sl.stop}]" for sl in grp.states]
    return [*lines, "    return dX", ""]


def group_step(g: int, grp: Any, zeros: str, extra: str = "") -> list[str]:
    """Lines (unindented) computing ``GN{g}``: one ``grp.method`` step of the group over
    its period from ``X`` at ``t``. ``zeros``: the expression of a new zero state vector;
    ``extra``: further arguments of ``grp{g}`` (the compiled module's ``, P, W``)."""
    T = float(grp.period)
    f = f"grp{g}"
    h = 0.5 * T
    out = ["S0 = X.copy()", f"K1 = {zeros}", f"{f}(t, S0, K1{extra})"]
    if grp.method == "euler":
        return [*out, f"GN{g} = S0 + {T!r} * K1"]
    return [*out, f"K2 = {zeros}", f"{f}(t + {h!r}, S0 + {h!r} * K1, K2{extra})",
            f"K3 = {zeros}", f"{f}(t + {h!r}, S0 + {h!r} * K2, K3{extra})",
            f"K4 = {zeros}", f"{f}(t + {T!r}, S0 + {T!r} * K3, K4{extra})",
            f"GN{g} = S0 + {T / 6.0!r} * ((K1 + K4) + (K2 + K3) * 2.0)"]


__all__ = ["generate_python", "group_function", "group_step"]
