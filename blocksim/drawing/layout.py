"""Laying out a diagram for drawing: boxes per level, layers, order and coordinates.

No Graphviz is needed. The picture is laid out left to right in layers, one diagram level at a
time: at each level the children (blocks and subsystems) are layered with networkx (longest
path over the wire graph with feedback edges set aside), ordered within a layer by the
barycentre heuristic, and a subsystem is drawn as a shaded cluster holding its own level's
layout. A ``[layout]`` table (``name = [column, row]``) overrides the automatic positions.
Blocks show their name, type and port names; wires are arrows from output port to input port,
feedback wires run below the level, and element selections (``x[4]``) label their wire.

The wires' geometry is in :mod:`blocksim.drawing.wires`, the matplotlib picture in
:mod:`blocksim.drawing.render`, DOT text in :mod:`blocksim.drawing.dot`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import networkx as nx

from blocksim.files import registry
from blocksim.model.block import Block
from blocksim.model.diagram import Diagram

# Geometry in points (the figure is drawn 1:1, 72 points per inch).
PORT_H = 15.0
HEADER = 30.0
GAP_X = 62.0
GAP_Y = 30.0
PAD = 16.0
TITLE = 18.0
TERM_W, TERM_H = 46.0, 18.0
BACK_STEP = 5.0
CHAR = 5.6  # width of one character at the port-label font size

COLORS = {"source": "#e2f0dd", "stateful": "#fde8cc", "static": "#dde7f6",
          "collapsed": "#e9e1f5", "terminal": "#ffffff"}
#: Blocks at a sample time are coloured by rate, as Simulink does: the fastest discrete rate
#: red, the next green, then blue, yellow, magenta, cyan (then again from red); continuous
#: blocks keep the colours above.
RATE_COLORS = ("#f4a6a6", "#a8dfa8", "#a9c4f0", "#f2de8a", "#dcb4ee", "#a6e3df")


def rate_colors(d: Diagram) -> dict[tuple[float, float], str]:
    """Every discrete rate (period, offset) of ``d`` and its subsystems -> its colour."""
    rates: set[tuple[float, float]] = set()

    def walk(x: Diagram) -> None:
        for node in (x, *x.blocks.values()):
            st = getattr(node, "sample_time", None)
            if st is not None and st.is_discrete:
                rates.add((st.period, st.offset))
        for child in x.blocks.values():
            if isinstance(child, Diagram):
                walk(child)

    walk(d)
    return {r: RATE_COLORS[k % len(RATE_COLORS)] for k, r in enumerate(sorted(rates))}


def node_color(b: Block | Diagram, palette: Mapping[tuple[float, float], str],
               inherited: Any = None) -> str:
    """A box's colour: its rate's (:func:`rate_colors`) if it runs at a sample time (its
    own, or ``inherited`` from the sampled subsystem it is in), else source / stateful /
    static (a collapsed subsystem: ``collapsed``)."""
    st = getattr(b, "sample_time", None)
    if (st is None or not st.is_discrete) and inherited is not None:
        st = inherited
    if st is not None and st.is_discrete:
        return palette.get((st.period, st.offset), RATE_COLORS[0])
    if isinstance(b, Diagram):
        return COLORS["collapsed"]
    return (COLORS["source"] if not b.input_ports else COLORS["stateful"] if b.n_states
            else COLORS["static"])


@dataclass
class Item:
    """A box at one level: a block, a subsystem (cluster or collapsed), or a terminal."""

    name: str
    kind: str  # "block" | "cluster" | "collapsed" | "in" | "out"
    w: float
    h: float
    ins: list[str] = field(default_factory=list)
    outs: list[str] = field(default_factory=list)
    type_name: str = ""
    color: str = COLORS["static"]
    sub: Level | None = None
    x: float = 0.0
    y: float = 0.0
    layer: float = 0.0
    order: float = 0.0


@dataclass
class Level:
    """The layout of one diagram level, in coordinates relative to its own origin."""

    diagram: Diagram
    prefix: str
    items: dict[str, Item]
    w: float = 0.0
    h: float = 0.0
    back: int = 0
    x: float = 0.0
    y: float = 0.0


def type_label(b: Block) -> str:
    """The block's registered type name (else its class's own type name)."""
    return registry.type_name_of(b) or b.type_name


def _block_item(name: str, b: Block | Diagram, kind: str,
                palette: Mapping[tuple[float, float], str], inherited: Any = None) -> Item:
    ins, outs = list(b.input_ports), list(b.output_ports)
    tname = "subsystem" if isinstance(b, Diagram) else type_label(b)
    color = node_color(b, palette, inherited)
    li = max((len(p) for p in ins), default=0)
    lo = max((len(p) for p in outs), default=0)
    w = max(84.0, 7.2 * len(name) + 16, 6.2 * len(tname) + 16, CHAR * (li + lo) + 34)
    h = HEADER + PORT_H * max(len(ins), len(outs), 1) + 4
    return Item(name, kind, w, h, ins, outs, tname, color)


def layout_level(d: Diagram, prefix: str = "", depth: int | None = None,
                 positions: Mapping[str, Any] | None = None,
                 palette: Mapping[tuple[float, float], str] | None = None,
                 inherited: Any = None) -> Level:
    """Lay out diagram ``d`` (recursively into subsystems down to ``depth`` levels); blocks
    at a sample time get their rate's colour from ``palette`` (default: ``d``'s rates)."""
    palette = rate_colors(d) if palette is None else palette
    items: dict[str, Item] = {}
    for name in d.exposed_inputs:
        items[f"@in.{name}"] = Item(name, "in", TERM_W + CHAR * max(0, len(name) - 5), TERM_H,
                                    outs=[name], color=COLORS["terminal"])
    for name, child in d.blocks.items():
        if isinstance(child, Diagram) and (depth is None or depth > 0):
            sub = layout_level(child, f"{prefix}{name}.", None if depth is None else depth - 1,
                               child.meta.get("layout"), palette,
                               child.sample_time if child.sample_time.is_discrete
                               else inherited)
            it = Item(name, "cluster", sub.w, sub.h, list(child.input_ports),
                      list(child.output_ports), cluster_title(child), sub=sub)
            items[name] = it
        else:
            items[name] = _block_item(name, child, "collapsed" if isinstance(child, Diagram)
                                      else "block", palette, inherited)
    for name in d.exposed_outputs:
        items[f"@out.{name}"] = Item(name, "out", TERM_W + CHAR * max(0, len(name) - 5), TERM_H,
                                     ins=[name], color=COLORS["terminal"])

    g = nx.DiGraph()
    g.add_nodes_from(items)
    for a, b, delay in _level_edges(d):
        if a != b:
            # An edge is a "delay" only if every wire on it leaves a state-only output.
            g.add_edge(a, b, delay=delay and g.get_edge_data(a, b, {}).get("delay", True))
    dag, back = _feedback(g, list(items))
    layer = _layers(dag, items)
    pos = dict(positions or {})
    for k, it in items.items():
        key = it.name if it.kind in ("in", "out") else k
        given = pos.get(key)
        if isinstance(given, (list, tuple)) and len(given) == 2:
            it.layer, it.order = float(given[0]), float(given[1])
        else:
            it.layer = float(layer[k])
    _order(dag, items, {k for k in items if (items[k].name if items[k].kind in ("in", "out")
                                                 else k) in pos})
    _place_terminals(g, items, pos)
    lv = Level(d, prefix, items, back=len(back))
    _coordinates(lv, {k for k in items if (items[k].name if items[k].kind in ("in", "out")
                                           else k) in pos})
    return lv


def cluster_title(d: Diagram) -> str:
    """A subsystem's title: the file or definition it came from, else its name."""
    src = d.meta.get("file_ref") or d.meta.get("subsystem") or d.name
    return f"{d.name}" if src == d.name else f"{src}"


def _state_only(child: Block | Diagram, port: str) -> bool:
    return isinstance(child, Block) and port in child.output_ports and not child.reads(port)


def _level_edges(d: Diagram) -> list[tuple[str, str, bool]]:
    """(source item, destination item, leaves a state-only output) per connection."""
    edges = [(w.src.block, w.dst.block, _state_only(d.blocks[w.src.block], w.src.port))
             for w in d.wires]
    for name, e in d.exposed_inputs.items():
        edges += [(f"@in.{name}", t.block, False) for t in e.targets]
    for name, e in d.exposed_outputs.items():
        edges.append((e.source.block, f"@out.{name}", False))
    return edges


def _feedback(g: nx.DiGraph, order: list[str]) -> tuple[nx.DiGraph, set[tuple[str, str]]]:
    """Split edges into a left-to-right DAG and the feedback edges drawn backwards.

    In a block diagram every loop passes through a state (an integrator, a plant, a filter):
    wires leaving state-only outputs are where loops can be cut without drawing an
    instantaneous signal backwards. So the wires that feed through set the order (declaration
    order breaks ties), and a state-output wire is drawn forward when it agrees with that
    order, as feedback otherwise.
    """
    rank = {n: i for i, n in enumerate(order)}
    instant = nx.DiGraph()
    instant.add_nodes_from(g.nodes)
    instant.add_edges_from((a, b) for a, b, dl in g.edges(data="delay") if not dl)
    instant, back = _acyclic(instant, order)
    pos = {n: i for i, n in enumerate(nx.lexicographical_topological_sort(instant,
                                                                          key=rank.get))}
    dag = nx.DiGraph(instant)
    for a, b, dl in g.edges(data="delay"):
        if dl:
            if pos[a] < pos[b]:
                dag.add_edge(a, b)
            else:
                back.add((a, b))
    return dag, back


def _acyclic(g: nx.DiGraph, order: list[str]) -> tuple[nx.DiGraph, set[tuple[str, str]]]:
    """Drop feedback edges found by a depth-first search that starts at the sources."""
    rank = {n: i for i, n in enumerate(order)}
    starts = sorted(g.nodes, key=lambda n: (g.in_degree(n) > 0, not n.startswith("@in."),
                                            rank[n]))
    state: dict[str, int] = {}
    back: set[tuple[str, str]] = set()
    for s in starts:
        if s in state:
            continue
        stack = [(s, iter(sorted(g.successors(s), key=rank.get)))]
        state[s] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                back.add((node, nxt))
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(sorted(g.successors(nxt), key=rank.get))))
    dag = nx.DiGraph()
    dag.add_nodes_from(g.nodes)
    dag.add_edges_from(e for e in g.edges if e not in back)
    return dag, back


def _layers(dag: nx.DiGraph, items: dict[str, Item]) -> dict[str, int]:
    layer: dict[str, int] = {}
    for n in nx.topological_sort(dag):
        preds = [layer[p] + 1 for p in dag.predecessors(n)]
        layer[n] = max(preds, default=0)
    has_in = any(it.kind == "in" for it in items.values())
    for k, it in items.items():
        if it.kind == "in":
            layer[k] = 0
        elif has_in:
            layer[k] = max(layer[k], 1)
    # Sources (no inputs) go just before their first consumer rather than all in column 0:
    # a disturbance is then drawn next to the sum it enters.
    for n in reversed(list(nx.topological_sort(dag))):
        if items[n].kind == "block" and dag.in_degree(n) == 0 and dag.out_degree(n) > 0:
            layer[n] = max(layer[n], min(layer[s] for s in dag.successors(n)) - 1)
    inner = [layer[k] for k, it in items.items() if it.kind != "out"]
    last = max(inner, default=0) + 1
    for k, it in items.items():
        if it.kind == "out":
            layer[k] = last
    return layer


def _order(dag: nx.DiGraph, items: dict[str, Item], fixed: set[str]) -> None:
    """Order items within each layer by the barycentre of their neighbours (a few sweeps)."""
    layers: dict[float, list[str]] = {}
    for k in items:
        if k not in fixed:
            layers.setdefault(items[k].layer, []).append(k)
    for ks in layers.values():
        for i, k in enumerate(ks):
            items[k].order = float(i)
    keys = sorted(layers)
    for sweep in range(4):
        seq = keys if sweep % 2 == 0 else list(reversed(keys))
        for lk in seq:
            ks = layers[lk]
            nbrs = dag.predecessors if sweep % 2 == 0 else dag.successors

            def bary(k: str, nbrs=nbrs) -> float:
                vals = [items[n].order for n in nbrs(k)]
                return sum(vals) / len(vals) if vals else items[k].order

            ks.sort(key=lambda k: (bary(k), items[k].order))
            for i, k in enumerate(ks):
                items[k].order = float(i)
    if fixed:
        # Automatic items go below the ones placed by hand.
        top = max((items[k].order for k in fixed), default=-1.0) + 1
        for k in items:
            if k not in fixed:
                items[k].order += top


def _place_terminals(g: nx.DiGraph, items: dict[str, Item], pos: Mapping[str, Any]) -> None:
    """Exposed ports sit left (inputs) and right (outputs) of everything, beside their blocks.

    Done after ordering so that hand-placed ``[layout]`` columns cannot put a block left of
    the input that feeds it.
    """
    inner = [it for it in items.values() if it.kind not in ("in", "out")]
    lo = min((it.layer for it in inner), default=0.0)
    hi = max((it.layer for it in inner), default=0.0)
    taken: dict[float, set[float]] = {}
    for k, it in items.items():
        if it.kind not in ("in", "out") or it.name in pos:
            continue
        it.layer = lo - 1 if it.kind == "in" else hi + 1
        nbrs = [items[n].order for n in (*g.successors(k), *g.predecessors(k))
                if items[n].kind not in ("in", "out")]
        row = float(round(sum(nbrs) / len(nbrs))) if nbrs else 0.0
        used = taken.setdefault(it.layer, set())
        while row in used:
            row += 1.0
        used.add(row)
        it.order = row


def _port_offset(it: Item, port: str, side: str) -> float:
    """Height of port ``port`` below the top of ``it`` (before absolute placement)."""
    if it.kind in ("in", "out"):
        return it.h / 2
    if it.kind == "cluster" and it.sub is not None:
        t = it.sub.items.get(f"@{side}.{port}")
        return t.y + t.h / 2 if t is not None else it.h / 2
    names = it.ins if side == "in" else it.outs
    i = names.index(port) if port in names else 0
    return HEADER + PORT_H * (i + 0.5)


def _links(d: Diagram) -> list[tuple[str, str, str, str]]:
    """(src item, src port, dst item, dst port) for every connection drawn at this level."""
    out = [(w.src.block, w.src.port, w.dst.block, w.dst.port) for w in d.wires]
    for name, e in d.exposed_inputs.items():
        out += [(f"@in.{name}", name, t.block, t.port) for t in e.targets]
    for name, e in d.exposed_outputs.items():
        out.append((e.source.block, e.source.port, f"@out.{name}", name))
    return out


def _coordinates(lv: Level, fixed: set[str] | None = None) -> None:
    """Columns from the layers; in each column, boxes in their order, each pulled to the
    height of the ports that feed it (so a signal path runs straight) and pushed down only as
    far as needed to clear the box above."""
    items = lv.items
    fixed = fixed or set()
    layers = sorted({it.layer for it in items.values()})
    col_w = {lk: max(it.w for it in items.values() if it.layer == lk) for lk in layers}
    x, col_x = PAD, {}
    for lk in layers:
        col_x[lk] = x
        x += col_w[lk] + GAP_X
    for it in items.values():
        it.x = col_x[it.layer] if it.kind == "out" else \
            col_x[it.layer] + (col_w[it.layer] - it.w) / 2
    links = [(a, _port_offset(items[a], pa, "out"), b, _port_offset(items[b], pb, "in"))
             for a, pa, b, pb in _links(lv.diagram) if a in items and b in items]
    row_unit = max((it.h for it in items.values()), default=0.0) + GAP_Y
    top = PAD + TITLE
    placed: set[str] = set()

    def stack(lk: float, want: dict[str, float]) -> None:
        y = top
        for k in sorted((k for k, it in items.items() if it.layer == lk),
                        key=lambda k: items[k].order):
            it = items[k]
            if k in fixed:
                goal = top + it.order * row_unit
            else:
                goal = want.get(k, y)
            it.y = max(goal, y)
            y = it.y + it.h + GAP_Y
            placed.add(k)

    for lk in layers:  # left to right: follow the inputs
        want: dict[str, float] = {}
        for k in (k for k, it in items.items() if it.layer == lk):
            ys = sorted(items[a].y + oa - ob for a, oa, b, ob in links
                        if b == k and a in placed and items[a].layer < lk)
            if ys:
                want[k] = ys[len(ys) // 2]
        stack(lk, want)
    for lk in reversed(layers):  # right to left: sources line up with what they feed
        want = {}
        for k in (k for k, it in items.items() if it.layer == lk):
            if any(b == k and items[a].layer < lk for a, _, b, _ in links):
                want[k] = items[k].y
                continue
            ys = sorted(items[b].y + ob - oa for a, oa, b, ob in links
                        if a == k and items[b].layer > lk)
            want[k] = ys[len(ys) // 2] if ys else items[k].y
        stack(lk, want)
    low = min(it.y for it in items.values()) if items else top
    for it in items.values():
        it.y += top - low
    bottom = max((it.y + it.h for it in items.values()), default=top)
    lv.w = x - GAP_X + PAD
    lv.h = bottom + PAD + lv.back * BACK_STEP + (8 if lv.back else 0)


def place(lv: Level, x0: float = 0.0, y0: float = 0.0) -> None:
    """Fix absolute positions (items of sub-levels are relative to their cluster)."""
    lv.x, lv.y = x0, y0
    for it in lv.items.values():
        it.x += x0
        it.y += y0
        if it.sub is not None:
            place(it.sub, it.x, it.y)
