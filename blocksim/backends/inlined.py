"""The inlined Python backend: scalar kernels inlined into the plan, signals in locals.

Same steps, kernels and argument values as :mod:`blocksim.backends.python`; what differs is
where values live. A signal is a local variable of the generated function (or a literal, when
it is known at build time), a state element is unpacked once into a local, and the
parameters of an inlined kernel are literals (:mod:`blocksim.backends.inline_kernels` does
the inlining). The code is therefore specialised on the parameter values: this backend keeps
the last few specialisations, keyed by the parameter vector, and a run binds one to its own
buffers (:class:`~blocksim.backends.generated.GeneratedCode`). A step whose kernel cannot be
inlined, or that evaluates ports in groups, is an ordinary call with its inputs gathered from
the locals. Outputs go to ``Y`` only in ``outputs(t, X)``.
"""

from __future__ import annotations

import re
import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np

from blocksim.backends.generated import EMPTY, Buffer, GeneratedCode, ParamRef, as_list
from blocksim.backends.inline_kernels import K, Namer, NotInlinable, R, V, inline_kernel, literal
from blocksim.plan import ExecutionPlan, Step

#: Specialisations kept per model, keyed by the parameter values baked into them.
CACHE_SIZE = 4
#: A state's local name in the generated source.
_X_NAME = re.compile(r"\bx(\d+)\b")
#: Above this many literal zero derivatives (the discrete states and held outputs, e.g. a
#: delay's buffer), ``dX`` is filled with zeros and only the other entries are written.
SPARSE_ZEROS = 64


class InlinedBackend:
    """The inlined plans of one execution plan, generated on demand and cached by ``P``."""

    def __init__(self, plan: ExecutionPlan, name: str, fallback: GeneratedCode):
        self.plan = plan
        self.name = name
        self.fallback = fallback
        self._cache: OrderedDict[bytes, GeneratedCode] = OrderedDict()
        self._lock = threading.Lock()

    def code_for(self, P: np.ndarray) -> GeneratedCode:
        """The inlined plan specialised on ``P`` (generated, or from the cache).

        When some output cannot be computed in order in the inlined form, or the emitted
        source is refused, the one-call-per-step plan (always correct) is returned.
        """
        key = np.ascontiguousarray(P, dtype=float).tobytes()
        with self._lock:
            code = self._cache.get(key)
            if code is not None:
                self._cache.move_to_end(key)
                return code
        try:
            code = generate_inlined(self.plan, self.name, P)
        except (NotInlinable, SyntaxError):
            code = self.fallback
        with self._lock:
            self._cache[key] = code
            while len(self._cache) > CACHE_SIZE:
                self._cache.popitem(last=False)
        return code


def generate_inlined(plan: ExecutionPlan, name: str, P: np.ndarray) -> GeneratedCode:
    """Write and compile the inlined plan of ``plan`` with the parameter values ``P``."""
    lay = plan.layout
    static: dict[str, Any] = {"EMPTY": EMPTY, "EMPTY_L": (), "array": np.array, "tl": as_list,
                              "tolist": np.ndarray.tolist, "FLOAT": np.float64}
    buffers: dict[str, Buffer] = {}
    params: dict[str, ParamRef] = {}
    namer = Namer(static)
    failed: set[tuple[int, str]] = set()
    inlined: set[int] = set()
    d_out: list[str] = []  # the derivatives' sources, in state order
    n_states = lay.n_states

    def try_inline(step: Step, args: list, lines: list[str]) -> list | None:
        li = step.leaf
        if not step.scalar or (li, step.kind) in failed:
            return None
        try:
            body, vals = inline_kernel(step.kernel, namer, args, step.n_values, step.into)
        except Exception:  # noqa: BLE001 - NotInlinable, or source the parser refuses:
            failed.add((li, step.kind))  # keep the call (noted once: both functions call it)
            return None
        # A readable marker; only name characters, and no dots, so that the generated
        # source keeps no attribute-like text (the tests look for attribute access).
        label = "".join(c if c.isalnum() or c == "_" else "/" for c in step.label)
        lines.append(f"    # {label} ({step.kind}, inlined)")
        lines.extend("    " + line for line in body)
        inlined.add(li)
        return vals

    def function(steps: Sequence[Step], derivatives: bool) -> list[str]:
        sig: dict[int, Any] = {}
        lines: list[str] = []

        def sig_src(i: int) -> str:
            # A signal not computed yet in this function is one that the reading call's
            # outputs do not depend on (declared reads): zeros, as for reads=().
            return literal(0.0, namer) if i not in sig else (
                sig[i].src if isinstance(sig[i], R) else literal(sig[i].v, namer))

        def set_signal(i: int, v: Any) -> None:
            if isinstance(v, R) and not v.atom:
                lines.append(f"    s{i} = {v.src}")
                v = R(f"s{i}", atom=True)
            sig[i] = v

        def call_args(step: Step) -> tuple[str, list]:
            li, s, idx, scalar = step.leaf, step.x, step.u, step.scalar
            xs = [R(f"x{j}", atom=True) for j in range(s.start, s.stop)]
            us = ([sig.get(int(i), K(0.0)) for i in idx] if step.reads
                  else [K(0.0)] * idx.size)
            ps = [K(v) for v in P[step.p].tolist()] if scalar else []
            if s.stop == s.start:
                xa = "EMPTY_L" if scalar else "EMPTY"
            else:
                xa = f"{'XL' if scalar else 'X'}[{s.start}:{s.stop}]"
            if idx.size == 0:
                ua = "EMPTY_L" if scalar else "EMPTY"
            elif not step.reads:
                buffers[f"Z{li}"] = Buffer(idx.size, scalar)
                ua = f"Z{li}"
            else:
                lst = "[" + ", ".join(sig_src(int(i)) for i in idx) + "]"
                ua = lst if scalar else f"array({lst})"
            pa = f"PL{li}" if scalar else f"P{li}"
            params[pa] = ParamRef(step.p, scalar)
            return f"t, {xa}, {ua}, {pa}", [R("t", atom=True), V(xs), V(us), V(ps)]

        def unpack(step: Step, first: int, n: int, expr: str, prefix: str) -> None:
            # A wrong number of values fails the unpacking (ValueError); the run's fault
            # location then names the block, as the length check does.
            names = [f"{prefix}{first + j}" for j in range(n)]
            if n == 1:
                v = f"{expr}[0]" if step.scalar else f"float({expr}[0])"
                lines.append(f"    {names[0]} = {v}")
            else:
                v = expr if step.scalar else f"tl({expr})"
                lines.append(f"    {', '.join(names)}, = {v}")

        def ordinary_call(step: Step, arg_src: str, fname: str, bname: str) -> str:
            static[fname] = step.kernel
            if step.into:
                buffers[bname] = Buffer(step.n_values, step.scalar)
                lines.append(f"    {fname}({arg_src}, {bname})")
                return bname
            return f"{fname}({arg_src})"

        for step in steps:
            arg_src, arg_vals = call_args(step)
            base = step.dst if step.whole else None
            if step.whole:
                vals = try_inline(step, arg_vals, lines)
                if vals is not None:
                    for j, v in enumerate(vals):
                        set_signal(base + j, v)
                    continue
                expr = ordinary_call(step, arg_src, f"f{step.index}", f"B{step.leaf}")
                unpack(step, base, step.n_values, expr, "s")
                for j in range(step.n_values):
                    sig[base + j] = R(f"s{base + j}", atom=True)
                continue
            # Ports evaluated in groups: the ordinary call, as in the plain backend.
            expr = ordinary_call(step, arg_src, f"f{step.index}", f"B{step.leaf}")
            if not step.into:
                lines.append(f"    _o = {expr}")
                expr = "_o"
            for st in step.stores:
                o, m, src = st.dst, st.size, st.src
                if m == 1:
                    v = f"{expr}[{src}]" if step.scalar else f"float({expr}[{src}])"
                    lines.append(f"    s{o} = {v}")
                else:
                    v = f"{expr}[{src}:{src + m}]"
                    v = v if step.scalar else f"tl({v})"
                    lines.append(f"    {', '.join(f's{o + i}' for i in range(m))}, = {v}")
                for i in range(m):
                    sig[o + i] = R(f"s{o + i}", atom=True)
        if not derivatives:
            missing = [i for i in range(lay.n_outputs) if i not in sig]
            if missing:
                raise NotInlinable(f"outputs {missing[:5]} never computed")
            out = ", ".join(sig_src(i) for i in range(lay.n_outputs))
            lines.append(f"    Y[:] = ({out},)" if lay.n_outputs else "    pass")
            return lines
        d_vals: list[str] = []
        for step in plan.derivative_steps:
            first, n = step.x.start, step.n_values
            arg_src, arg_vals = call_args(step)
            vals = try_inline(step, arg_vals, lines)
            if vals is not None:
                for j, v in enumerate(vals):
                    if isinstance(v, R) and not v.atom:
                        lines.append(f"    d{first + j} = {v.src}")
                        v = R(f"d{first + j}", atom=True)
                    # float(): a new dX array built from literals must be a float one
                    d_vals.append(v.src if isinstance(v, R) else literal(float(v.v), namer))
                continue
            expr = ordinary_call(step, arg_src, f"g{step.index}", f"D{step.index}")
            unpack(step, first, n, expr, "d")
            d_vals += [f"d{first + j}" for j in range(n)]
        d_out.extend(d_vals)
        return lines

    def head(body: list[str]) -> list[str]:
        text = "\n".join(body)
        used = sorted(j for j in {int(k) for k in _X_NAME.findall(text)} if j < n_states)
        names = ", ".join(f"x{j}" for j in range(n_states))
        if 2 * len(used) < n_states:  # a few states (e.g. beside a delay's buffer): by index
            lists = ["    XL = tolist(X)"] if used or "XL[" in text else []
            return [*lists, *(f"    x{j} = XL[{j}]" for j in used), *body]
        if "XL[" in text:  # an ordinary call takes its states as a slice of the list
            return ["    XL = tolist(X)", *([f"    {names}, = XL"] if names else []), *body]
        if used:
            return [f"    {names}, = tolist(X)", *body]
        return body

    def write_dx(target: str) -> list[str]:
        # Mostly literal zeros: one fill, then the other entries; else one tuple.
        zero = literal(0.0, namer)
        if sum(v == zero for v in d_out) <= SPARSE_ZEROS:
            return [f"    {target}[:] = ({', '.join(d_out)},)"]
        return [f"    {target}.fill(0.0)",
                *(f"    {target}[{j}] = {v}" for j, v in enumerate(d_out) if v != zero)]

    out_body = function(plan.output_steps, False)
    rhs_body = function(plan.rhs_output_steps, True)
    dx = f"({', '.join(d_out)},)"
    # rhs_new serves scipy's solvers, which want a new array per call: one array built
    # from the values costs less than allocating one and copying into it (unless most of
    # them are zeros).
    sparse = write_dx("dX") if d_out else []
    if len(sparse) > 1:
        static["empty"] = np.empty
        new = [f"    dX = empty({n_states})", *write_dx("dX"), "    return dX"]
    else:
        new = [f"    return array({dx if d_out else '()'}, FLOAT)"]
    src = ["def outputs(t, X):", *head(out_body), "    return Y", "",
           "def rhs(t, X, dX):", *head(rhs_body), *sparse, "    return dX", "",
           "def rhs_new(t, X):", *head(rhs_body), *new, ""]
    return GeneratedCode("\n".join(src), f"<blocksim inlined plan of {name!r}>", static, buffers,
                         params, lay.n_outputs, info={"inlined_blocks": sorted(inlined)})


__all__ = ["CACHE_SIZE", "InlinedBackend", "generate_inlined"]
