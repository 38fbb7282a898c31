"""Compilation: from a checked, flattened diagram to a flat execution plan.

Everything that can be decided before the run is decided here: the execution order, the slices
of the engine-owned state vector, the parameter vector, the gather indices that assemble each
block's input, and preallocated buffers. The result is straight-line Python source, compiled
once; the right-hand side the solver calls does no name look-ups, no validation and no graph
work. Two plans are written: one statement per block call (the reference), and the default one
in which scalar kernels are inlined (:mod:`blocksim.inline`) and signals are local variables.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from networkx import ancestors as nx_ancestors

from .diagram import Diagram
from .errors import DiagramError, FastPathError, suggest
from .flatten import FlatModel, Inport, flatten
from .graph import Call, check_loops, port_graph, schedule
from .inline import K, Namer, NotInlinable, R, V, inline_kernel, literal
from .ports import Port

if TYPE_CHECKING:
    from .fast.plan import FastPlan

_EMPTY = np.zeros(0)
#: Plans with inlined kernels kept per model, keyed by the parameter values baked into them.
_PLAN_CACHE_SIZE = 4


def inlining_default() -> bool:
    """Whether plans inline scalar kernels: ``$BLOCKSIM_INLINE`` (``1`` default, ``0`` off)."""
    return os.environ.get("BLOCKSIM_INLINE", "1").strip().lower() not in ("0", "false", "no",
                                                                           "off")


class _LayoutError(RuntimeError):
    """A block function returned the wrong number of values (found by locate_fault)."""


def _as_list(v: Any) -> list:
    """An array kernel's result as a list of Python floats."""
    return v.tolist() if hasattr(v, "tolist") else [float(e) for e in v]


@dataclass(frozen=True)
class SignalInfo:
    """Where a logged signal lives in the output buffer ``Y``."""

    index: np.ndarray  # flat indices into Y
    shape: tuple[int, ...]
    unit: str | None = None

    @property
    def size(self) -> int:
        return int(self.index.size)


class CompiledModel:
    """A diagram compiled to a flat plan. Create with ``Diagram.build()``.

    Attributes:
        name: the diagram name.
        leaves: qualified leaf names, in layout order.
        n_states, n_outputs, n_params: sizes of the flat vectors X, Y, P.
        P: the parameter vector (edit it with :meth:`set_param`).
        x0: the default initial state.
        signals: ``"block.port"`` (and exposed outputs) -> :class:`SignalInfo`.
        state_slices: leaf name -> slice of X. ``state_names``: one name per element of X.
        param_slices: ``"block.param"`` -> (slice of P, shape).
        calls: the execution schedule.
        inlining: whether the plain path runs the inlined plan; ``inlined_blocks``: the leaf
            indices whose kernels it inlines (:meth:`set_inlining`).
    """

    def __init__(self, flat: FlatModel, name: str = "diagram", *, inline: bool | None = None):
        self.flat = flat
        self.name = name
        self.source = flat.source
        leaves = flat.leaves
        self.blocks = [leaf.block for leaf in leaves]
        self.leaves = [leaf.name for leaf in leaves]
        self.leaf_index = {n: i for i, n in enumerate(self.leaves)}

        # -- layout of Y (outputs), X (states), P (parameters) -----------------------------
        self.out_offset: dict[tuple[int, str], int] = {}
        self.leaf_out: list[slice] = []
        k = 0
        for li, blk in enumerate(self.blocks):
            start = k
            for p, port in blk.output_ports.items():
                self.out_offset[(li, p)] = k
                k += port.size
            self.leaf_out.append(slice(start, k))
        self.n_outputs = k
        self.leaf_x: list[slice] = []
        k = 0
        for blk in self.blocks:
            self.leaf_x.append(slice(k, k + blk.n_states))
            k += blk.n_states
        self.n_states = k
        self.leaf_p: list[slice] = []
        pv = []
        k = 0
        for blk in self.blocks:
            v = blk.param_vector()
            pv.append(v)
            self.leaf_p.append(slice(k, k + v.size))
            k += v.size
        self.n_params = k
        self.P = np.concatenate(pv) if pv else np.zeros(0)
        self.x0 = np.concatenate([b.x0 for b in self.blocks]) if self.blocks else np.zeros(0)

        # -- gather indices: leaf input vector u = Y[gather[li]] ------------------------------
        self.gather: list[np.ndarray] = []
        self.leaf_in: list[dict[str, slice]] = []
        for li, blk in enumerate(self.blocks):
            idx: list[int] = []
            slices = {}
            for p in blk.input_ports:
                start = len(idx)
                idx.extend(self.out_offset[(s[0], s[1])] + s[2] for s in flat.drivers[(li, p)])
                slices[p] = slice(start, len(idx))
            self.gather.append(np.array(idx, dtype=np.intp))
            self.leaf_in.append(slices)

        # -- names ------------------------------------------------------------------------------
        self.signals: dict[str, SignalInfo] = {}
        for li, blk in enumerate(self.blocks):
            for p, port in blk.output_ports.items():
                o = self.out_offset[(li, p)]
                self.signals[f"{self.leaves[li]}.{p}"] = SignalInfo(
                    np.arange(o, o + port.size), port.shape, port.unit)
        # Top-level exposed outputs, then subsystem outputs ("ctrl.u"): aliases of leaf outputs.
        for oname, (srcs, port) in [*flat.outputs.items(),
                                    *flat.sub_outputs.items()]:
            idx = np.array([self.out_offset[(s[0], s[1])] + s[2] for s in srcs], dtype=np.intp)
            if oname not in self.signals:
                self.signals[oname] = SignalInfo(idx, port.shape, port.unit)
        self.state_slices = {self.leaves[li]: self.leaf_x[li]
                             for li, b in enumerate(self.blocks) if b.n_states}
        self.state_names = [f"{self.leaves[li]}.{s}" for li, b in enumerate(self.blocks)
                            for s in b.state_names]
        self.param_slices: dict[str, tuple[slice, tuple[int, ...]]] = {}
        for li, blk in enumerate(self.blocks):
            base = self.leaf_p[li].start
            for pname, (sl, shape) in blk.param_slices().items():
                self.param_slices[f"{self.leaves[li]}.{pname}"] = (
                    slice(base + sl.start, base + sl.stop), shape)
        self.inputs = dict(flat.inputs)  # exposed input name -> leaf index of its Inport

        # -- schedule and generated code -------------------------------------------------------
        g = port_graph(flat)
        check_loops(g, flat.source or f"diagram '{name}'")
        self.graph = g
        self.calls: list[Call] = schedule(flat, g)
        self.stateful = [li for li, b in enumerate(self.blocks) if b.n_states]
        self.Y = np.zeros(self.n_outputs)
        self._generate()
        #: whether the plain path's plan inlines scalar kernels (:meth:`set_inlining`)
        self.inlining = inlining_default() if inline is None else bool(inline)
        self._plans: dict[bytes, tuple[Any, Any, Any, str, list[int]]] = {}
        if self.inlining:
            self._install_inlined()

    # ------------------------------------------------------------------------------------------
    def _needed_for_derivatives(self) -> set[int]:
        """Indices of the calls whose outputs reach some state derivative.

        The other calls (outputs that are only logged, like a ground-truth monitor) are left
        out of the right-hand side and evaluated only when a sample is logged.
        """
        g = self.graph
        targets = [("in", li, p) for li in self.stateful for p in self.blocks[li].input_ports]
        needed_ports: set = set()
        for node in targets:
            if node in g and node not in needed_ports:
                needed_ports.add(node)
                needed_ports.update(nx_ancestors(g, node))
        return {k for k, call in enumerate(self.calls)
                if any(("out", call.leaf, p) in needed_ports for p in call.ports)}

    def output_kernel(self, call: Call) -> tuple[Callable[..., Any], bool, bool]:
        """The kernel a schedule entry calls, as ``(fn, into, subset)``.

        ``subset``: ``fn`` is the block's cheaper kernel returning only ``call.ports``,
        concatenated (:meth:`Block.output_function_for`); ``into``: ``fn`` writes all of the
        block's outputs into its last argument (:attr:`Block.outputs_into`); neither: ``fn``
        returns all of them. Every plan (plain, inlined, batched, compiled) asks here.
        """
        li = call.leaf
        blk = self.blocks[li]
        if call.ports != tuple(blk.output_ports):
            part = blk.output_function_for(call.ports)
            if part is not None:
                return part, False, True
        into = self._out_into[li]
        if into is not None:
            return into, True, False
        return self._out_fns[li], False, False

    def _generate(self) -> None:
        """Write and compile the plain path: ``outputs(t, X)`` and ``rhs(t, X, dX)``.

        The generated code keeps every signal in one Python list ``YL`` while it runs and
        copies it into the numpy buffer ``Y`` only when outputs are logged: list indexing
        and slicing cost a fraction of numpy's per-call overhead on tiny arrays. Blocks with
        scalar kernels (:attr:`Block.scalar_kernel`) read lists of Python floats; the others
        get numpy arrays and their results are turned back into lists.
        """
        ny = self.n_outputs
        YL = [0.0] * ny
        env: dict[str, Any] = {"EMPTY": _EMPTY, "EMPTY_L": (), "Y": self.Y, "YL": YL,
                               "array": np.array, "tl": _as_list, "NY": ny,
                               "tolist": np.ndarray.tolist, "LayoutError": _LayoutError}
        self._YL = YL
        self._out_fns = [b.output_function() for b in self.blocks]
        self._der_fns = [b.derivative_function() for b in self.blocks]
        # In-place kernels (Block.outputs_into) write into a per-block buffer instead of
        # returning a new list; the returning forms above serve analysis and diagnosis.
        self._out_into = [b.output_function_into() for b in self.blocks]
        self._der_into = [b.derivative_function_into() if b.n_states else None
                          for b in self.blocks]
        scalar = [bool(getattr(b, "scalar_kernel", False)) for b in self.blocks]
        self._param_lists = [self.P[self.leaf_p[li]].tolist() if scalar[li] else None
                             for li in range(len(self.blocks))]

        def gathered(li: int) -> str:
            idx = self.gather[li]
            a = int(idx[0])
            if np.array_equal(idx, np.arange(a, a + idx.size)):
                return f"YL[{a}:{a + idx.size}]"
            return "[" + ", ".join(f"YL[{int(i)}]" for i in idx) + "]"

        def u_expr(li: int, reads: bool = True) -> str:
            idx = self.gather[li]
            if idx.size == 0:
                return "EMPTY_L" if scalar[li] else "EMPTY"
            if not reads:
                # The outputs of this call read no input (declared, and checked by
                # blocksim.testing): hand the kernel zeros instead of gathering.
                env[f"Z{li}"] = [0.0] * idx.size if scalar[li] else np.zeros(idx.size)
                return f"Z{li}"
            return gathered(li) if scalar[li] else f"array({gathered(li)})"

        def x_expr(li: int) -> str:
            s = self.leaf_x[li]
            if s.stop == s.start:
                return "EMPTY_L" if scalar[li] else "EMPTY"
            return f"{'XL' if scalar[li] else 'X'}[{s.start}:{s.stop}]"

        def p_expr(li: int) -> str:
            if scalar[li]:
                env[f"PL{li}"] = self._param_lists[li]
                return f"PL{li}"
            env[f"P{li}"] = self.P[self.leaf_p[li]]
            return f"P{li}"

        def store(target: str, lo: int, n: int, expr: str, li: int) -> str:
            if n == 1:
                v = f"{expr}[0]" if scalar[li] else f"float({expr}[0])"
                return f"    {target}[{lo}] = {v}"
            v = expr if scalar[li] else f"tl({expr})"
            return f"    {target}[{lo}:{lo + n}] = {v}"

        def buffer(name: str, li: int, n: int) -> str:
            env[name] = [0.0] * n if scalar[li] else np.zeros(n)
            return name

        needed = self._needed_for_derivatives()
        out_lines: list[str] = []
        rhs_lines: list[str] = []
        for k, call in enumerate(self.calls):
            li = call.leaf
            blk = self.blocks[li]
            full = tuple(blk.output_ports)
            reads = any(blk.reads(p) for p in call.ports)
            fn, is_into, subset = self.output_kernel(call)
            into = fn if is_into else None
            env[f"f{k}"] = fn
            args = f"t, {x_expr(li)}, {u_expr(li, reads)}, {p_expr(li)}"
            lines = []
            base = self.leaf_out[li].start
            n_out = self.leaf_out[li].stop - base
            if into is not None:
                expr = buffer(f"B{li}", li, n_out)
                lines.append(f"    f{k}({args}, {expr})")
            else:
                expr = f"f{k}({args})"
            if call.ports == full:
                lines.append(store("YL", base, n_out, expr, li))
            else:
                # A block-provided kernel returns exactly these ports, concatenated; the full
                # kernel returns all of them and only these are kept.
                if into is None:
                    lines.append(f"    _o = {expr}")
                    expr = "_o"
                j = 0
                for p in call.ports:
                    o, m = self.out_offset[(li, p)], blk.output_ports[p].size
                    src = j if subset else o - base
                    lines.append(store("YL", o, m, f"{expr}[{src}:{src + m}]", li)
                                 .replace(f"{expr}[{src}:{src + m}][0]", f"{expr}[{src}]"))
                    j += m
            out_lines += lines
            if k in needed:
                rhs_lines += lines
        der_lines = []
        for li in self.stateful:
            s = self.leaf_x[li]
            args = f"t, {x_expr(li)}, {u_expr(li)}, {p_expr(li)}"
            if self._der_into[li] is not None:
                env[f"g{li}"] = self._der_into[li]
                expr = buffer(f"D{li}", li, s.stop - s.start)
                der_lines.append(f"    g{li}({args}, {expr})")
            else:
                env[f"g{li}"] = self._der_fns[li]
                expr = f"g{li}({args})"
            der_lines.append(store("dL", s.start, s.stop - s.start, expr, li))
        self.pruned_calls = [self.calls[k] for k in range(len(self.calls)) if k not in needed]
        env["dL"] = [0.0] * self.n_states
        uses_xl = any(scalar[li] and self.blocks[li].n_states for li in range(len(self.blocks)))
        head = ["    XL = tolist(X)"] if uses_xl else []
        # A kernel returning the wrong number of values would resize the list and shift every
        # signal after it: one length check per evaluation catches that (then locate_fault
        # names the block).
        check = ["    if len(YL) != NY:", "        raise LayoutError()"]
        src = ["def outputs(t, X):", *head, *out_lines, *check, "    Y[:] = YL", "    return Y",
               "", "def rhs(t, X, dX):", *head, *rhs_lines, *der_lines, *check,
               "    if len(dL) != len(dX):", "        raise LayoutError()",
               "    dX[:] = dL", "    return dX", ""]
        self.source_code = "\n".join(src)
        code = compile(self.source_code, f"<blocksim plan of {self.name}>", "exec")
        exec(code, env)  # our own generated source, built only from integers and names
        self.outputs: Callable[[float, np.ndarray], np.ndarray] = env["outputs"]
        self.rhs_into: Callable[[float, np.ndarray, np.ndarray], np.ndarray] = env["rhs"]
        self._env = env
        rhs_into, n = self.rhs_into, self.n_states

        def rhs_new(t: float, X: np.ndarray) -> np.ndarray:
            return rhs_into(t, X, np.empty(n))

        self._rhs_new = rhs_new
        #: the one-call-per-block plan (outputs, rhs_into, rhs_new, source), for set_inlining
        self._call_plan = (self.outputs, self.rhs_into, rhs_new, self.source_code)
        #: leaf indices of the blocks whose kernels the current plan inlines
        self.inlined_blocks: list[int] = []

    # -- the plan with inlined kernels ---------------------------------------------------------
    def set_inlining(self, on: bool) -> None:
        """Switch the plain path between the inlined plan (default) and one call per block.

        Both compute the same numbers; the one-call-per-block plan is the reference the
        tests compare against, and easier to read when debugging a block.
        """
        self.inlining = bool(on)
        if self.inlining:
            self._install_inlined()
        else:
            self.outputs, self.rhs_into, self._rhs_new, self.source_code = self._call_plan
            self.inlined_blocks = []

    def _install_inlined(self) -> None:
        """Use the inlined plan for the current parameter values (generated or cached)."""
        key = self.P.tobytes()
        plan = self._plans.get(key)
        if plan is None:
            try:
                plan = self._generate_inlined()
            except (NotInlinable, SyntaxError):
                # Some output is never computed in order, or the emitted source is refused:
                # the one-call-per-block plan is always correct.
                plan = (*self._call_plan, [])
            if len(self._plans) >= _PLAN_CACHE_SIZE:
                self._plans.pop(next(iter(self._plans)))
            self._plans[key] = plan
        (self.outputs, self.rhs_into, self._rhs_new, self.source_code,
         self.inlined_blocks) = plan
        self._plan_key = key

    def _generate_inlined(self) -> tuple[Any, Any, Any, str, list[int]]:
        """The plain path with scalar kernels inlined and signals in local variables.

        Same schedule, kernels and argument values as :meth:`_generate`; what differs is
        where values live. A signal is a local variable of the generated function (or a
        literal, when it is known at build time), a state element is unpacked once into a
        local, and the parameters of an inlined kernel are literals: the plan is generated
        again when ``P`` changes (:meth:`refresh_params`; a few plans are cached, so a
        ``simulate(params=...)`` that sets and restores parameters does not regenerate).
        A block whose kernel cannot be inlined (:mod:`blocksim.inline`), or that is
        evaluated in groups of ports, is called exactly as in :meth:`_generate`, with its
        inputs gathered from the locals. Outputs go to ``Y`` only in ``outputs(t, X)``.
        """
        env: dict[str, Any] = {"EMPTY": _EMPTY, "EMPTY_L": (), "Y": self.Y, "array": np.array,
                               "tl": _as_list, "tolist": np.ndarray.tolist}
        namer = Namer(env)
        scalar = [bool(getattr(b, "scalar_kernel", False)) for b in self.blocks]
        for li, lst in enumerate(self._param_lists):
            if lst is not None:
                env[f"PL{li}"] = lst
            else:
                env[f"P{li}"] = self.P[self.leaf_p[li]]
        failed: set[tuple[int, str]] = set()
        inlined: set[int] = set()
        d_out: list[str] = []  # the derivatives' sources, in state order

        def try_inline(li: int, kind: str, fn: Any, args: list, n: int, into: bool,
                       lines: list[str]) -> list | None:
            if not scalar[li] or (li, kind) in failed:
                return None
            try:
                body, vals = inline_kernel(fn, namer, args, n, into)
            except Exception:  # noqa: BLE001 - NotInlinable, or source the parser refuses:
                failed.add((li, kind))  # keep the call (noted once: both functions call it)
                return None
            # A readable marker; only name characters, and no dots, so that the generated
            # source keeps no attribute-like text (the tests look for attribute access).
            label = "".join(c if c.isalnum() or c == "_" else "/" for c in self.leaves[li])
            lines.append(f"    # {label} ({kind}, inlined)")
            lines.extend("    " + line for line in body)
            inlined.add(li)
            return vals

        def function(calls: Sequence[int], derivatives: bool) -> list[str]:
            sig: dict[int, Any] = {}
            lines: list[str] = []
            x_names = [f"x{j}" for j in range(self.n_states)]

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

            def call_args(li: int, reads: bool = True) -> tuple[str, list]:
                s = self.leaf_x[li]
                idx = self.gather[li]
                xs = [R(x_names[j], atom=True) for j in range(s.start, s.stop)]
                if reads:
                    us = [sig.get(int(i), K(0.0)) for i in idx]
                else:
                    us = [K(0.0)] * idx.size
                ps = [K(v) for v in self._param_lists[li]] if scalar[li] else []
                # the ordinary call's arguments
                if s.stop == s.start:
                    xa = "EMPTY_L" if scalar[li] else "EMPTY"
                else:
                    xa = f"{'XL' if scalar[li] else 'X'}[{s.start}:{s.stop}]"
                if idx.size == 0:
                    ua = "EMPTY_L" if scalar[li] else "EMPTY"
                elif not reads:
                    env[f"Z{li}"] = [0.0] * idx.size if scalar[li] else np.zeros(idx.size)
                    ua = f"Z{li}"
                else:
                    lst = "[" + ", ".join(sig_src(int(i)) for i in idx) + "]"
                    ua = lst if scalar[li] else f"array({lst})"
                pa = f"PL{li}" if scalar[li] else f"P{li}"
                return f"t, {xa}, {ua}, {pa}", [R("t", atom=True), V(xs), V(us), V(ps)]

            def unpack(li: int, first: int, n: int, expr: str, prefix: str) -> None:
                # A wrong number of values fails the unpacking (ValueError); the run's fault
                # location (locate_fault) then names the block, as the length check did.
                names = [f"{prefix}{first + j}" for j in range(n)]
                if n == 1:
                    v = f"{expr}[0]" if scalar[li] else f"float({expr}[0])"
                    lines.append(f"    {names[0]} = {v}")
                else:
                    v = expr if scalar[li] else f"tl({expr})"
                    lines.append(f"    {', '.join(names)}, = {v}")

            for k in calls:
                call = self.calls[k]
                li = call.leaf
                blk = self.blocks[li]
                full = tuple(blk.output_ports)
                reads = any(blk.reads(p) for p in call.ports)
                base = self.leaf_out[li].start
                n_out = self.leaf_out[li].stop - base
                arg_src, arg_vals = call_args(li, reads)
                if call.ports == full:
                    into = self._out_into[li]
                    vals = try_inline(li, "outputs", into or self._out_fns[li], arg_vals,
                                      n_out, into is not None, lines)
                    if vals is not None:
                        for j, v in enumerate(vals):
                            set_signal(base + j, v)
                        continue
                    env[f"f{k}"] = into or self._out_fns[li]
                    if into is not None:
                        env[f"B{li}"] = [0.0] * n_out if scalar[li] else np.zeros(n_out)
                        lines.append(f"    f{k}({arg_src}, B{li})")
                        expr = f"B{li}"
                    else:
                        expr = f"f{k}({arg_src})"
                    unpack(li, base, n_out, expr, "s")
                    for j in range(n_out):
                        sig[base + j] = R(f"s{base + j}", atom=True)
                    continue
                # Ports evaluated in groups: the ordinary call, as in _generate.
                fn, is_into, subset = self.output_kernel(call)
                env[f"f{k}"] = fn
                if is_into:
                    env[f"B{li}"] = [0.0] * n_out if scalar[li] else np.zeros(n_out)
                    lines.append(f"    f{k}({arg_src}, B{li})")
                    expr = f"B{li}"
                else:
                    lines.append(f"    _o = f{k}({arg_src})")
                    expr = "_o"
                j = 0
                for p in call.ports:
                    o, m = self.out_offset[(li, p)], blk.output_ports[p].size
                    src = j if subset else o - base
                    if m == 1:
                        v = f"{expr}[{src}]" if scalar[li] else f"float({expr}[{src}])"
                        lines.append(f"    s{o} = {v}")
                    else:
                        v = f"{expr}[{src}:{src + m}]"
                        v = v if scalar[li] else f"tl({v})"
                        lines.append(f"    {', '.join(f's{o + i}' for i in range(m))}, = {v}")
                    for i in range(m):
                        sig[o + i] = R(f"s{o + i}", atom=True)
                    j += m
            if not derivatives:
                missing = [i for i in range(self.n_outputs) if i not in sig]
                if missing:
                    raise NotInlinable(f"outputs {missing[:5]} never computed")
                out = ", ".join(sig_src(i) for i in range(self.n_outputs))
                lines.append(f"    Y[:] = ({out},)" if self.n_outputs else "    pass")
                return lines
            d_vals: list[str] = []
            for li in self.stateful:
                s = self.leaf_x[li]
                n = s.stop - s.start
                arg_src, arg_vals = call_args(li)
                into = self._der_into[li]
                vals = try_inline(li, "derivatives", into or self._der_fns[li], arg_vals, n,
                                  into is not None, lines)
                if vals is not None:
                    for j, v in enumerate(vals):
                        if isinstance(v, R) and not v.atom:
                            lines.append(f"    d{s.start + j} = {v.src}")
                            v = R(f"d{s.start + j}", atom=True)
                        # float(): a new dX array built from literals must be a float one
                        d_vals.append(v.src if isinstance(v, R) else literal(float(v.v), namer))
                    continue
                env[f"g{li}"] = into or self._der_fns[li]
                if into is not None:
                    env[f"D{li}"] = [0.0] * n if scalar[li] else np.zeros(n)
                    lines.append(f"    g{li}({arg_src}, D{li})")
                    expr = f"D{li}"
                else:
                    expr = f"g{li}({arg_src})"
                unpack(li, s.start, n, expr, "d")
                d_vals += [f"d{s.start + j}" for j in range(n)]
            d_out.extend(d_vals)
            return lines

        def head(body: list[str]) -> list[str]:
            text = "\n".join(body)
            names = ", ".join(f"x{j}" for j in range(self.n_states))
            if "XL[" in text:  # an ordinary call takes its states as a slice of the list
                return ["    XL = tolist(X)", *([f"    {names}, = XL"] if names else []), *body]
            if any(f"x{j}" in text for j in range(self.n_states)):
                return [f"    {names}, = tolist(X)", *body]
            return body

        needed = self._needed_for_derivatives()
        out_body = function(range(len(self.calls)), False)
        rhs_body = function([k for k in range(len(self.calls)) if k in needed], True)
        dx = f"({', '.join(d_out)},)"
        env["FLOAT"] = np.float64
        # rhs_new serves scipy's solvers, which want a new array per call: one array built
        # from the values costs less than allocating one and copying into it.
        src = ["def outputs(t, X):", *head(out_body), "    return Y", "",
               "def rhs(t, X, dX):", *head(rhs_body), *([f"    dX[:] = {dx}"] if d_out else []),
               "    return dX", "",
               "def rhs_new(t, X):", *head(rhs_body), f"    return array({dx if d_out else '()'}, "
               "FLOAT)", ""]
        source = "\n".join(src)
        code = compile(source, f"<blocksim inlined plan of {self.name}>", "exec")
        exec(code, env)  # our own generated source: kernels' code re-emitted, names, literals
        return env["outputs"], env["rhs"], env["rhs_new"], source, sorted(inlined)

    # -- the compiled fast path -------------------------------------------------------------------
    def fast_plan(self) -> FastPlan:
        """The compiled fast path of this model (:mod:`blocksim.fast`), built on first use.

        Building generates and compiles the model's numba module, or loads it from the disk
        cache; later calls (and every :func:`blocksim.simulate` of this model) reuse it.
        Parameters are passed at each call, so :meth:`set_param` needs no rebuild.

        Raises:
            FastPathError: the fast path cannot run this model (numba missing, a block not
                compilable); the reason is remembered, so a second call fails at once.
        """
        plan = self.__dict__.get("_fast")
        if plan is None:
            from .fast import build_plan

            try:
                plan = build_plan(self)
            except FastPathError as err:
                plan = err
            self._fast = plan
        if isinstance(plan, FastPathError):
            raise FastPathError(str(plan), plan.blocks)
        return plan

    # -- the plain calls -------------------------------------------------------------------------
    def rhs(self, t: float, X: np.ndarray) -> np.ndarray:
        """x' at (t, X) as a new array (what scipy's solvers want)."""
        return self._rhs_new(t, X)

    # -- the interpreted path (analysis, diagnosis): same kernels, explicit P, perturbations ---
    def evaluate(
        self,
        t: float,
        X: np.ndarray,
        P: np.ndarray | None = None,
        *,
        input_offset: Mapping[int, np.ndarray] | None = None,
        check: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``Y`` and derivatives ``dX`` at (t, X), with parameter vector ``P``.

        ``input_offset`` maps a leaf index to an array added to that leaf's gathered input (for
        linearisation at input ports). With ``check=True`` the first non-finite output or
        derivative raises ``FloatingPointError`` naming the block and port.
        """
        P = self.P if P is None else P
        Y = np.zeros(self.n_outputs)
        dX = np.zeros(self.n_states)
        off = input_offset or {}

        def u_of(li: int) -> np.ndarray:
            u = Y[self.gather[li]]
            if li in off:
                u = u + off[li]
            return u

        for call in self.calls:
            li = call.leaf
            y = np.asarray(self._out_fns[li](t, X[self.leaf_x[li]], u_of(li), P[self.leaf_p[li]]),
                           dtype=float).reshape(-1)
            base = self.leaf_out[li].start
            for p in call.ports:
                o = self.out_offset[(li, p)]
                n = self.blocks[li].output_ports[p].size
                Y[o:o + n] = y[o - base:o - base + n]
                if check and not np.all(np.isfinite(Y[o:o + n])):
                    raise FloatingPointError(f"{self.leaves[li]}.{p}")
        for li in self.stateful:
            d = self._der_fns[li](t, X[self.leaf_x[li]], u_of(li), P[self.leaf_p[li]])
            dX[self.leaf_x[li]] = d
            if check and not np.all(np.isfinite(dX[self.leaf_x[li]])):
                raise FloatingPointError(f"{self.leaves[li]} (derivative)")
        return Y, dX

    def diagnose(self, t: float, X: np.ndarray) -> tuple[str, str, str] | None:
        """Where the first non-finite value appears at (t, X): (block, port, detail) or None.

        ``detail`` is the block's own explanation (:meth:`Block.explain`), or ``""``.
        """
        for li in self.stateful:
            if not np.all(np.isfinite(X[self.leaf_x[li]])):
                return self.leaves[li], "state", ""
        try:
            self.evaluate(t, X, check=True)
        except FloatingPointError as e:
            where = str(e)
            if where.endswith(" (derivative)"):
                blk, port = where[: -len(" (derivative)")], "derivative"
            else:
                blk, _, port = where.rpartition(".")
            li = self.leaf_index[blk]
            Y, _ = self.evaluate(t, X)
            try:
                detail = self.blocks[li].explain(t, X[self.leaf_x[li]], Y[self.gather[li]],
                                                 self.P[self.leaf_p[li]]) or ""
            except Exception as exc:  # an explanation must never hide the original failure
                detail = f"(explain() failed: {exc})"
            return blk, port, detail
        return None

    def locate_fault(self, t: float, X: np.ndarray) -> tuple[str, str, BaseException] | None:
        """Which block function raises at (t, X): (block, "outputs"|"derivatives", error).

        Also flags a kernel that returns a bare scalar where a tuple or array is required.
        Scalar kernels get lists of Python floats, as in the run, so that they fail the same
        way (``1.0 / 0.0`` raises on floats; on numpy scalars it only warns).
        """
        Y = np.zeros(self.n_outputs)

        def args(li: int) -> tuple:
            x, u, p = X[self.leaf_x[li]], Y[self.gather[li]], self.P[self.leaf_p[li]]
            if getattr(self.blocks[li], "scalar_kernel", False):
                return t, x.tolist(), u.tolist(), p.tolist()
            return t, x, u, p

        for call in self.calls:
            li = call.leaf
            try:
                y = self._out_fns[li](*args(li))
                if np.ndim(y) == 0:
                    raise TypeError("outputs() returned a bare scalar; return a tuple such as "
                                    "(value,) or an array")
                y = np.asarray(y, dtype=float).reshape(-1)
                want = self.leaf_out[li].stop - self.leaf_out[li].start
                if y.size != want:
                    raise ValueError(f"outputs() returned {y.size} values; the output ports "
                                     f"declare {want}")
                Y[self.leaf_out[li]] = y
            except Exception as exc:
                return self.leaves[li], "outputs", exc
        for li in self.stateful:
            try:
                d = self._der_fns[li](*args(li))
                if np.ndim(d) == 0:
                    raise TypeError("derivatives() returned a bare scalar; return a tuple such "
                                    "as (value,) or an array")
                np.asarray(d, dtype=float).reshape(self.blocks[li].n_states)
            except Exception as exc:
                return self.leaves[li], "derivatives", exc
        return None

    # -- names and values ------------------------------------------------------------------------
    def breakpoints(self) -> list[float]:
        """Sorted union of the blocks' breakpoints."""
        out: set[float] = set()
        for li, b in enumerate(self.blocks):
            out.update(float(v) for v in b.breakpoints(self.P[self.leaf_p[li]]))
        return sorted(v for v in out if math.isfinite(v))

    def signal(self, name: str) -> SignalInfo:
        """Look up a signal by ``block.port`` (or exposed output name), with element selection."""
        from .diagram import parse_selection

        base, sel = name, None
        if name.endswith("]") and "[" in name:
            base, _, rest = name.partition("[")
            sel = rest[:-1]
        if base not in self.signals:
            raise DiagramError(f"{self.name}: unknown signal {base!r}" + suggest(base,
                                                                                  self.signals))
        info = self.signals[base]
        if sel is None:
            return info
        idx = parse_selection(sel, info.size, f"signal {name!r}")
        shape = (len(idx),) if len(idx) > 1 else ()
        return SignalInfo(info.index[list(idx)], shape, info.unit)

    def refresh_params(self) -> None:
        """Copy ``P`` into the Python lists the scalar kernels read on the plain path.

        ``set_param`` and ``simulate`` call it; call it yourself after writing into ``P``
        directly.
        """
        for li, lst in enumerate(self._param_lists):
            if lst is not None:
                lst[:] = self.P[self.leaf_p[li]].tolist()
        if self.inlining and self.P.tobytes() != self._plan_key:
            self._install_inlined()  # the inlined plan has the parameter values as literals

    def set_param(self, name: str, value: Any) -> None:
        """Set parameter ``block.param`` in place (no rebuild needed)."""
        if name not in self.param_slices:
            raise DiagramError(f"{self.name}: unknown parameter {name!r}" + suggest(
                name, self.param_slices))
        sl, shape = self.param_slices[name]
        v = np.asarray(value, dtype=float)
        if v.size != sl.stop - sl.start:
            raise DiagramError(f"{self.name}: parameter {name!r} has shape {shape}, got "
                               f"{v.shape}")
        self.P[sl] = v.reshape(-1)
        self.refresh_params()

    def get_param(self, name: str) -> np.ndarray:
        """Current value of ``block.param``."""
        if name not in self.param_slices:
            raise DiagramError(f"{self.name}: unknown parameter {name!r}" + suggest(
                name, self.param_slices))
        sl, shape = self.param_slices[name]
        return self.P[sl].reshape(shape).copy()

    def set_input(self, name: str, value: Any) -> None:
        """Set the constant value of a top-level exposed input."""
        if name not in self.inputs:
            raise DiagramError(f"{self.name}: unknown input {name!r}" + suggest(name,
                                                                                 self.inputs))
        self.set_param(f"{name}.value", value)

    def initial_state(self, overrides: Mapping[str, Sequence[float]] | None = None) -> np.ndarray:
        """The default initial state with per-block overrides ``{"block": [...]}``."""
        x = self.x0.copy()
        for blk, val in (overrides or {}).items():
            if blk not in self.state_slices:
                raise DiagramError(f"{self.name}: no stateful block {blk!r}" + suggest(
                    blk, self.state_slices))
            sl = self.state_slices[blk]
            v = np.asarray(val, dtype=float).reshape(-1)
            if v.size != sl.stop - sl.start:
                raise DiagramError(f"{self.name}: block {blk!r} has {sl.stop - sl.start} states, "
                                   f"initial state given has {v.size}")
            x[sl] = v
        return x

    def summary(self) -> str:
        """One line: blocks, wires, states, execution order length."""
        n_wires = sum(len(v) for v in self.flat.drivers.values())
        n_blocks = sum(1 for b in self.blocks if not isinstance(b, Inport))
        return (f"{self.name}: {n_blocks} blocks, {n_wires} wired elements, {self.n_states} "
                f"states, {len(self.calls)} calls in the execution order, "
                f"{self.n_outputs} output elements")

    def simulate(self, t_end: float, **kwargs: Any):
        """Run; see :func:`blocksim.simulate.simulate`."""
        from .simulate import simulate

        return simulate(self, t_end, **kwargs)


def compile_diagram(diagram: Diagram, *, name: str | None = None,
                    inline: bool | None = None) -> CompiledModel:
    """Flatten ``diagram``, check it and compile its execution plan.

    ``inline`` chooses the plain path's plan (see :meth:`CompiledModel.set_inlining`);
    ``None`` follows ``$BLOCKSIM_INLINE``.
    """
    flat = flatten(diagram)
    return CompiledModel(flat, name or diagram.name, inline=inline)


def port_of(model: CompiledModel, leaf: int, port: str) -> Port:
    """The declared input port ``port`` of leaf ``leaf``."""
    return model.blocks[leaf].input_ports[port]
