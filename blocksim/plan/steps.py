"""The execution plan: the ordered steps one evaluation of a diagram makes, decided once.

A step is one kernel call: which function, whether it returns its values or writes them into
a buffer, where its ``x``, ``u`` and ``p`` come from, whether it reads its inputs or gets
zeros, and where each value it produces goes. Every backend (plain Python, inlined Python,
numba, batched, the interpreter used for analysis and fault location) compiles or walks these
same steps; none of them decides any of this again.

Two sequences make up a plan:

* ``output_steps``: every output evaluation, in schedule order. A step with ``in_rhs`` is
  needed for some state derivative; the others (outputs that are only logged, like a
  ground-truth monitor) are evaluated only when a sample is logged;
* ``derivative_steps``: one per stateful leaf, in state order, writing ``x'``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import networkx as nx
import numpy as np

from blocksim.model.block import Block
from blocksim.model.graph import Call
from blocksim.plan.hybrid import (
    EMPTY_INDEX,
    GUARDS,
    UPDATES,
    Guard,
    HitStep,
    Latch,
    Rate,
    SampledGroup,
    collect_rates,
    group_names,
    held_outputs_into,
    rate_of,
    zero_derivatives_into,
)
from blocksim.plan.layout import Layout

OUTPUTS = "outputs"
DERIVATIVES = "derivatives"


@dataclass(frozen=True)
class Store:
    """One run of values a step produces: ``size`` values from position ``src`` of the
    kernel's result go to position ``dst`` of ``Y`` (outputs) or ``dX`` (derivatives)."""

    dst: int
    src: int
    size: int


@dataclass(frozen=True)
class Step:
    """One kernel call of the plan.

    Attributes:
        kind: :data:`OUTPUTS` or :data:`DERIVATIVES`.
        leaf: the leaf index; ``label`` its qualified name; ``block`` the block.
        ports: the output ports this step computes (empty for derivatives).
        kernel: the function called. With ``into`` it is an in-place kernel
            ``f(t, x, u, p, out)`` writing ``n_values`` values into ``out``; otherwise it
            returns ``n_values`` values.
        subset: ``kernel`` is the block's cheaper kernel returning only ``ports``,
            concatenated (:meth:`Block.output_function_for`).
        whole: the step's values go, all of them and in order, to one run starting at
            ``stores[0].dst``; otherwise ``stores`` lists the runs (ports evaluated in groups).
        stores: where the values go.
        x, p: the leaf's slices of ``X`` and ``P``.
        u: the indices into ``Y`` of the leaf's input vector (may be empty).
        reads: whether ``u`` is gathered; ``False``: the outputs read no input (declared,
            and checked by :mod:`blocksim.testing`), so the kernel gets zeros of that length,
            since those inputs may not be computed yet.
        scalar: the kernel is written for lists of Python floats too
            (:attr:`Block.scalar_kernel`): the Python backends pass lists.
        in_rhs: an output step needed for some state derivative.
        full_kernel: the block's returning kernel for all its outputs (or its derivatives):
            what the interpreter calls, taking ``ports`` from its result.
        index: the step's position in its sequence.
        rate: for a step of a discrete leaf, the index of its rate in ``plan.rates``; -1
            otherwise.
    """

    kind: str
    leaf: int
    label: str
    block: Block
    ports: tuple[str, ...]
    kernel: Callable[..., Any]
    into: bool
    subset: bool
    n_values: int
    whole: bool
    stores: tuple[Store, ...]
    x: slice
    p: slice
    u: np.ndarray
    reads: bool
    scalar: bool
    in_rhs: bool
    full_kernel: Callable[..., Any]
    index: int
    rate: int = -1

    @property
    def n_full(self) -> int:
        """Length of ``full_kernel``'s result (all the block's outputs, or its states)."""
        return self.block.output_size() if self.kind == OUTPUTS else self.block.n_states

    @property
    def dst(self) -> int:
        """Where a whole step's values start."""
        return self.stores[0].dst

    @property
    def u_contiguous(self) -> int | None:
        """The start in ``Y`` when ``u`` is one contiguous run, else ``None``."""
        if self.u.size == 0:
            return None
        a = int(self.u[0])
        return a if np.array_equal(self.u, np.arange(a, a + self.u.size)) else None


def output_kernel(block: Block, ports: tuple[str, ...]) -> tuple[Callable[..., Any], bool, bool]:
    """The kernel evaluating ``ports`` of ``block``, as ``(fn, into, subset)``.

    ``subset``: the block's cheaper kernel returning only ``ports``; ``into``: its in-place
    kernel for all outputs; neither: its returning kernel for all outputs.
    """
    if ports != tuple(block.output_ports):
        part = block.output_function_for(ports)
        if part is not None:
            return part, False, True
    into = block.output_function_into()
    if into is not None:
        return into, True, False
    return block.output_function(), False, False


def needed_for_derivatives(layout: Layout, calls: list[Call], graph: nx.DiGraph) -> set[int]:
    """Indices of the calls whose outputs reach some state derivative (between hits: a
    discrete leaf's held outputs read no input, and its states have no derivative; a
    discrete leaf evaluated live, ``layout.leaf_live``, reads what its ports declare)."""
    disc = {li for li, r in enumerate(layout.leaf_rate) if r.is_discrete}
    held = {li for li in disc if not layout.leaf_live[li]}
    if held:
        graph = graph.copy()
        graph.remove_edges_from([(a, b) for a, b in graph.edges
                                 if a[0] == "in" and b[0] == "out" and a[1] in held])
    targets = [("in", li, p) for li in layout.stateful if li not in disc
               for p in layout.blocks[li].input_ports]
    needed_ports: set = set()
    for node in targets:
        if node in graph and node not in needed_ports:
            needed_ports.add(node)
            needed_ports.update(nx.ancestors(graph, node))
    return {k for k, call in enumerate(calls)
            if any(("out", call.leaf, p) in needed_ports for p in call.ports)}


class ExecutionPlan:
    """The frozen plan of one model: its layout, schedule and steps.

    Attributes:
        layout: the :class:`~blocksim.plan.layout.Layout`.
        calls: the schedule (:class:`~blocksim.model.graph.Call` per output evaluation).
        output_steps: one :class:`Step` per call, in schedule order.
        derivative_steps: one :class:`Step` per stateful leaf, in state order.
        rhs_output_steps: the output steps with ``in_rhs``.
        pruned_calls: the calls left out of the right-hand side (only logged).
    """

    def __init__(self, layout: Layout, calls: list[Call], graph: nx.DiGraph):
        self.layout = layout
        self.calls = tuple(calls)
        #: the discrete rates (:class:`~blocksim.plan.hybrid.Rate`), sorted by period
        self.rates: tuple[Rate, ...] = collect_rates(layout.blocks, layout.leaves,
                                                     layout.leaf_rate)
        needed = needed_for_derivatives(layout, calls, graph)
        out_steps = []
        hit_steps = []
        for k, call in enumerate(calls):
            live = self._output_step(k, call, k in needed)
            r = rate_of(self.rates, call.leaf)
            if r < 0:
                out_steps.append(live)
                hit_steps.append(HitStep(live, -1, None, ()))
                continue
            if layout.leaf_live[call.leaf]:
                # outputs evaluated live at every time: one step, no held variant or latch
                live = replace(live, rate=r)
                out_steps.append(live)
                hit_steps.append(HitStep(live, -1, None, ()))
                continue
            held = self._held_step(k, live, r)
            out_steps.append(held)
            hit_steps.append(HitStep(replace(live, rate=r), r, held, self._latch(live)))
        self.output_steps: tuple[Step, ...] = tuple(out_steps)
        der = [self._derivative_step(i, li) for i, li in enumerate(layout.stateful)]
        for li, held_x in enumerate(layout.leaf_held):
            if held_x is not None:
                der.append(self._zero_step(len(der), li, held_x))
        self.derivative_steps: tuple[Step, ...] = tuple(der)
        self.rhs_output_steps = tuple(s for s in self.output_steps if s.in_rhs)
        self.pruned_calls = tuple(c for k, c in enumerate(calls) if k not in needed)
        #: every output evaluation at a hit, in schedule order (live and held variants)
        self.hit_steps: tuple[HitStep, ...] = tuple(hit_steps)
        #: one update step per discrete leaf with states (layout order)
        self.update_steps: tuple[Step, ...] = tuple(
            self._update_step(i, li, rate_of(self.rates, li)) for i, li in enumerate(
                [li for li, b in enumerate(layout.blocks)
                 if layout.leaf_rate[li].is_discrete and b.n_states
                 and not layout.leaf_method[li]]))
        #: continuous leaves run at a sample time, by group (:class:`SampledGroup`)
        self.groups: tuple[SampledGroup, ...] = tuple(
            self._group(name) for name in group_names(layout))
        guards = []
        first = 0
        for li, b in enumerate(layout.blocks):
            n = int(b.n_guards)
            if n:
                guards.append(self._guard(len(guards), li, first, n))
                first += n
        #: the leaves' zero-crossing guards (:class:`~blocksim.plan.hybrid.Guard`)
        self.guards: tuple[Guard, ...] = tuple(guards)
        self.n_guards = first

    @property
    def hybrid(self) -> bool:
        """Whether the plan has discrete rates (the integrators then call ``hit``)."""
        return bool(self.rates)

    def _group(self, name: str) -> SampledGroup:
        lay = self.layout
        members = [li for li, g in enumerate(lay.leaf_group) if g == name]
        r = rate_of(self.rates, members[0])
        method = next(lay.leaf_method[li] for li in members if lay.leaf_method[li])
        outs = tuple(h.step for h in self.hit_steps if h.step.leaf in members)
        stateful = [li for li in members if lay.blocks[li].n_states]
        ders = tuple(self._derivative_step(i, li, real=True) for i, li in enumerate(stateful))
        return SampledGroup(name, r, method, self.rates[r].period, outs, ders,
                            tuple(lay.leaf_x[li] for li in stateful))

    def _held_step(self, k: int, live: Step, r: int) -> Step:
        lay = self.layout
        li = live.leaf
        held_x = lay.leaf_held[li]
        base = lay.leaf_out[li].start
        n_full = lay.leaf_out[li].stop - base
        if live.whole:
            stores = live.stores
        else:
            stores = tuple(Store(st.dst, st.dst - base, st.size) for st in live.stores)
        return Step(OUTPUTS, li, live.label, live.block, live.ports, held_outputs_into, True,
                    False, n_full, live.whole, stores, held_x, live.p, EMPTY_INDEX, False,
                    True, live.in_rhs, held_outputs, k, r)

    def _latch(self, live: Step) -> tuple[Latch, ...]:
        lay = self.layout
        li = live.leaf
        base = lay.leaf_out[li].start
        h0 = lay.leaf_held[li].start
        return tuple(Latch(h0 + st.dst - base, st.dst, st.size) for st in live.stores)

    def _zero_step(self, i: int, li: int, s: slice) -> Step:
        lay = self.layout
        n = s.stop - s.start
        return Step(DERIVATIVES, li, lay.leaves[li], lay.blocks[li], (), zero_derivatives_into,
                    True, False, n, True, (Store(s.start, 0, n),), s, lay.leaf_p[li], EMPTY_INDEX,
                    False, True, True, zero_derivatives, i, rate_of(self.rates, li))

    def _update_step(self, i: int, li: int, r: int) -> Step:
        lay = self.layout
        blk = lay.blocks[li]
        s = lay.leaf_x[li]
        into = blk.update_function_into()
        full = blk.update_function()
        n = s.stop - s.start
        return Step(UPDATES, li, lay.leaves[li], blk, (), into or full, into is not None,
                    False, n, True, (Store(s.start, 0, n),), s, lay.leaf_p[li], lay.gather[li],
                    True, _scalar(blk), False, full, i, r)

    def _guard(self, i: int, li: int, first: int, n: int) -> Guard:
        lay = self.layout
        blk = lay.blocks[li]
        into = blk.guards_into
        full = blk.guard_function()
        step = Step(GUARDS, li, lay.leaves[li], blk, (), into or full, into is not None, False,
                    n, True, (Store(first, 0, n),), lay.leaf_x[li], lay.leaf_p[li],
                    lay.gather[li], True, _scalar(blk), False, full, i,
                    rate_of(self.rates, li))
        dirs = tuple(int(d) for d in blk.guard_directions) or (0,) * n
        return Guard(step, first, n, dirs, tuple(blk.guard_label(k) for k in range(n)),
                     tuple(blk.is_terminal(k) for k in range(n)))

    def _output_step(self, k: int, call: Call, in_rhs: bool) -> Step:
        lay = self.layout
        li = call.leaf
        blk = lay.blocks[li]
        fn, into, subset = output_kernel(blk, call.ports)
        base = lay.leaf_out[li].start
        n_full = lay.leaf_out[li].stop - base
        whole = call.ports == tuple(blk.output_ports)
        if whole:
            stores = (Store(base, 0, n_full),)
            n_values = n_full
        else:
            runs = []
            j = 0
            for p in call.ports:
                o, m = lay.out_offset[(li, p)], blk.output_ports[p].size
                runs.append(Store(o, j if subset else o - base, m))
                j += m
            stores = tuple(runs)
            n_values = j if subset else n_full
        return Step(OUTPUTS, li, lay.leaves[li], blk, call.ports, fn, into, subset, n_values,
                    whole, stores, lay.leaf_x[li], lay.leaf_p[li], lay.gather[li],
                    any(blk.reads(p) for p in call.ports), _scalar(blk), in_rhs,
                    blk.output_function(), k)

    def _derivative_step(self, i: int, li: int, real: bool = False) -> Step:
        lay = self.layout
        blk = lay.blocks[li]
        s = lay.leaf_x[li]
        if lay.leaf_rate[li].is_discrete and not real:
            return self._zero_step(i, li, s)
        into = blk.derivative_function_into()
        full = blk.derivative_function()
        n = s.stop - s.start
        return Step(DERIVATIVES, li, lay.leaves[li], blk, (), into or full, into is not None,
                    False, n, True, (Store(s.start, 0, n),), s, lay.leaf_p[li], lay.gather[li],
                    True, _scalar(blk), True, full, i)

    def steps_of(self, leaf: int) -> list[Step]:
        """Every step that calls a kernel of ``leaf``."""
        return [s for s in (*self.output_steps, *self.derivative_steps,
                            *(h.step for h in self.hit_steps if h.rate >= 0),
                            *self.update_steps, *(g.step for g in self.guards))
                if s.leaf == leaf]


def held_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The returning form of :func:`~blocksim.plan.hybrid.held_outputs_into`."""
    return np.array(x, dtype=float)


def zero_derivatives(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The returning form of :func:`~blocksim.plan.hybrid.zero_derivatives_into`."""
    return np.zeros(len(x))


def _scalar(block: Block) -> bool:
    return bool(getattr(block, "scalar_kernel", False))


__all__ = ["DERIVATIVES", "GUARDS", "OUTPUTS", "UPDATES", "ExecutionPlan", "Step", "Store",
           "needed_for_derivatives", "output_kernel"]
