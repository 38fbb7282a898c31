"""Flattening: turn a hierarchical diagram into leaf blocks and element-level connections.

Subsystems disappear here: every leaf input element learns which leaf output element drives
it. All wiring checks that need the whole picture (an input driven twice, an input left
unconnected) happen in this pass; the per-wire checks (names, shapes, units) already happened
when the wire was made.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import CONTINUOUS, SampleTime, check_method

if TYPE_CHECKING:
    from blocksim.model.diagram import Diagram, Endpoint

# A source element: (leaf index, output port name, flat element index).
Src = tuple[int, str, int]
# A target element: (leaf index, input port name, flat element index).
Tgt = tuple[int, str, int]


class Inport(Block):
    """Stand-in for a top-level exposed input: outputs a constant parameter ``value``."""

    def __init__(self, port: Port, value: float | list | None = None):
        import numpy as np

        v = np.zeros(port.shape) if value is None else np.broadcast_to(
            np.asarray(value, dtype=float), port.shape)
        super().__init__(outputs={"y": Port(port.shape, port.dtype, port.unit, reads=())},
                         params={"value": v})

    @staticmethod
    def outputs(t, x, u, p):
        return p


@dataclass
class Leaf:
    """A leaf block with its qualified name (``sub.block``).

    ``rate`` is the rate the leaf runs at: its block's own, or that of the sampled
    subsystem it is in; ``method`` is ``"rk4"``/``"euler"`` for a continuous leaf run at a
    sample time (its states advance once per period), else ``""``; ``group`` names that
    subsystem (or the block itself)."""

    name: str
    block: Block
    rate: SampleTime = CONTINUOUS
    method: str = ""
    group: str = ""


@dataclass
class FlatModel:
    """Leaves plus, for every leaf input port, the source of each of its elements."""

    leaves: list[Leaf]
    drivers: dict[tuple[int, str], list[Src]]
    labels: dict[tuple[int, str], list[str]]
    #: top-level exposed inputs: name -> leaf index of its Inport
    inputs: dict[str, int] = field(default_factory=dict)
    #: top-level exposed outputs: name -> source elements
    outputs: dict[str, tuple[list[Src], Port]] = field(default_factory=dict)
    source: str = ""
    #: exposed outputs of subsystems, by qualified name (``"ctrl.u"``) -> source elements
    sub_outputs: dict[str, tuple[list[Src], Port]] = field(default_factory=dict)

    def leaf_index(self) -> dict[str, int]:
        """Qualified name -> leaf index."""
        return {leaf.name: i for i, leaf in enumerate(self.leaves)}


def flatten(diagram: Diagram) -> FlatModel:
    """Flatten ``diagram``; raises :class:`DiagramError` on wiring faults."""
    leaves: list[Leaf] = []
    driven: dict[Tgt, tuple[Src, str]] = {}
    hints: dict[Tgt, str] = {}
    stack: list[int] = []

    top_inputs: dict[str, int] = {}
    for name, exp in diagram.exposed_inputs.items():
        if name in diagram.blocks:
            raise DiagramError(f"{diagram.where()}: exposed input {name!r} has the same name as "
                               "a block")
        top_inputs[name] = len(leaves)
        leaves.append(Leaf(name, Inport(exp.port)))

    sub_outputs: dict[str, tuple[list[Src], Port]] = {}
    out_map, in_map = _flatten(diagram, "", leaves, driven, hints, stack, sub_outputs)

    for name, li in top_inputs.items():
        port = leaves[li].block.output_ports["y"]
        for k, tgts in enumerate(in_map[name]):
            for tgt in tgts:
                _drive(driven, tgt, (li, "y", k), f"exposed input '{name}'", leaves)
        del port

    drivers: dict[tuple[int, str], list[Src]] = {}
    labels: dict[tuple[int, str], list[str]] = {}
    missing: list[str] = []
    for li, leaf in enumerate(leaves):
        for pname, port in leaf.block.input_ports.items():
            row, lab = [], []
            for e in range(port.size):
                got = driven.get((li, pname, e))
                if got is None:
                    sel = "" if port.size == 1 else f"[{e}]"
                    hint = hints.get((li, pname, e), "")
                    missing.append(f"{leaf.name}.{pname}{sel}{hint}")
                    continue
                row.append(got[0])
                lab.append(got[1])
            drivers[(li, pname)] = row
            labels[(li, pname)] = lab
    if missing:
        more = f" (and {len(missing) - 8} more)" if len(missing) > 8 else ""
        raise DiagramError(f"{diagram.where()}: unconnected input"
                           f"{'s' if len(missing) > 1 else ''}: " + ", ".join(missing[:8]) + more
                           + "; wire a source to each, or expose it as a diagram input")
    outputs = {name: (srcs, diagram.exposed_outputs[name].port) for name, srcs in out_map.items()}
    return FlatModel(leaves, drivers, labels, top_inputs, outputs, diagram.source, sub_outputs)


def _drive(driven: dict, tgt: Tgt, src: Src, label: str, leaves: list[Leaf]) -> None:
    if tgt in driven:
        li, pname, e = tgt
        size = leaves[li].block.input_ports[pname].size
        sel = "" if size == 1 else f"[{e}]"
        raise DiagramError(f"input {leaves[li].name}.{pname}{sel} is driven twice: by "
                           f"{driven[tgt][1]} and by {label}")
    driven[tgt] = (src, label)


def _leaf(qname: str, block: Block, sampled: tuple[SampleTime, str, str] | None) -> Leaf:
    """The leaf of ``block``; ``sampled``: the enclosing sampled subsystem's (rate, method,
    name), if any."""
    own = block.sample_time
    if own.is_discrete and block.n_states and block.update_function() is None:
        # a continuous block given a sample time: a sampled group of its own
        method = check_method(getattr(block, "sample_method", "rk4"), f"block '{qname}'")
        return Leaf(qname, block, own, method, qname)
    if sampled is None:
        return Leaf(qname, block, own)
    rate, method, group = sampled
    if own.is_discrete:
        ratio = own.period / rate.period
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise DiagramError(
                f"block '{qname}' runs at period {own.period:g} s inside the subsystem "
                f"'{group}' run at period {rate.period:g} s: a discrete block inside a sampled "
                "subsystem must run at a multiple of its period")
        return Leaf(qname, block, own)
    if own.kind == "constant":
        return Leaf(qname, block, own)
    return Leaf(qname, block, rate, method if block.n_states else "", group)


def _flatten(d: Diagram, prefix: str, leaves: list[Leaf], driven: dict, hints: dict,
             stack: list[int], sub_outputs: dict | None = None,
             sampled: tuple[SampleTime, str, str] | None = None):
    if id(d) in stack:
        raise DiagramError(f"{d.where()}: diagram contains itself")
    stack.append(id(d))
    src_of: dict[str, dict[str, list[Src]]] = {}
    tgt_of: dict[str, dict[str, list[list[Tgt]]]] = {}
    for cname, child in d.blocks.items():
        qname = prefix + cname
        if not isinstance(child, Block):  # a subsystem (Diagram.add admits only these two)
            inner = sampled
            if child.sample_time.is_discrete:
                if sampled is not None:
                    raise DiagramError(f"subsystem '{qname}' has a sample time inside the "
                                       f"sampled subsystem '{sampled[2]}': give the rate to "
                                       "one of them")
                inner = (child.sample_time, child.sample_method, qname)
            o, i = _flatten(child, qname + ".", leaves, driven, hints, stack, sub_outputs,
                            inner)
            if sub_outputs is not None:
                # Subsystem outputs are signals too ("ctrl.u"), for logging and linearising.
                for oname, srcs in o.items():
                    sub_outputs[f"{qname}.{oname}"] = (srcs, child.exposed_outputs[oname].port)
            src_of[cname] = o
            tgt_of[cname] = i
            for iname, rows in i.items():
                for tgts in rows:
                    for t in tgts:
                        hints.setdefault(t, f" (through input '{iname}' of subsystem '{qname}')")
        else:
            li = len(leaves)
            leaves.append(_leaf(qname, child, sampled))
            src_of[cname] = {p: [(li, p, e) for e in range(port.size)]
                             for p, port in child.output_ports.items()}
            tgt_of[cname] = {p: [[(li, p, e)] for e in range(port.size)]
                             for p, port in child.input_ports.items()}

    def sel(rows: list, ep: Endpoint) -> list:
        return rows if ep.sel is None else [rows[i] for i in ep.sel]

    for w in d.wires:
        srcs = sel(src_of[w.src.block][w.src.port], w.src)
        tgts = sel(tgt_of[w.dst.block][w.dst.port], w.dst)
        where = f"{w.where}: " if w.where else ""
        label = f"wire '{w}' ({where.rstrip(': ') or d.where()})"
        for s, ts in zip(srcs, tgts, strict=True):
            for t in ts:
                _drive(driven, t, s, label, leaves)

    out_map = {name: sel(src_of[e.source.block][e.source.port], e.source)
               for name, e in d.exposed_outputs.items()}
    in_map: dict[str, list[list[Tgt]]] = {}
    for name, e in d.exposed_inputs.items():
        rows: list[list[Tgt]] = [[] for _ in range(e.port.size)]
        for ep in e.targets:
            for k, ts in enumerate(sel(tgt_of[ep.block][ep.port], ep)):
                rows[k].extend(ts)
        in_map[name] = rows
    stack.pop()
    return out_map, in_map
