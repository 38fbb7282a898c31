"""Graphviz DOT text of a diagram: record nodes with ports, subsystems as clusters."""

from __future__ import annotations

from blocksim.drawing.layout import cluster_title, node_color, rate_colors, type_label
from blocksim.drawing.wires import selection_label
from blocksim.model.diagram import Diagram, Endpoint


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _rec(s: str) -> str:
    out = s
    for ch in "\\{}|<>\"":
        out = out.replace(ch, "\\" + ch)
    return out


def to_dot(diagram: Diagram, *, depth: int | None = None) -> str:
    """Graphviz DOT text: record nodes with ports, subsystems as clusters."""
    lines = ["digraph " + _q(diagram.name) + " {", "  rankdir=LR;",
             '  node [shape=record, fontname="Helvetica", fontsize=10, style=filled];',
             '  edge [fontname="Helvetica", fontsize=8];']
    edges: list[str] = []
    palette = rate_colors(diagram)

    def node_id(prefix: str, name: str) -> str:
        return _q(prefix + name)

    def ep_ids(d: Diagram, prefix: str, ep: Endpoint, side: str, lvl_depth: int | None
               ) -> str:
        child = d.blocks[ep.block]
        if isinstance(child, Diagram) and (lvl_depth is None or lvl_depth > 0):
            term = "@in." if side == "in" else "@out."
            return node_id(f"{prefix}{ep.block}.", term + ep.port)
        compass = "w" if side == "in" else "e"
        return f"{node_id(prefix, ep.block)}:{_q(ep.port)}:{compass}"

    def level(d: Diagram, prefix: str, indent: str, lvl_depth: int | None,
              inherited: object = None) -> None:
        for name in d.exposed_inputs:
            lines.append(f"{indent}{node_id(prefix, '@in.' + name)} [shape=cds, label={_q(name)},"
                         " fillcolor=white];")
        for name in d.exposed_outputs:
            lines.append(f"{indent}{node_id(prefix, '@out.' + name)} [shape=cds, "
                         f"label={_q(name)}, fillcolor=white];")
        for name, child in d.blocks.items():
            if isinstance(child, Diagram) and (lvl_depth is None or lvl_depth > 0):
                lines.append(f"{indent}subgraph {_q('cluster_' + prefix + name)} {{")
                lines.append(f"{indent}  label={_q(name + ' (' + cluster_title(child) + ')')};"
                             " style=\"filled,dashed\"; fillcolor=\"#f4f4f4\";")
                level(child, f"{prefix}{name}.", indent + "  ",
                      None if lvl_depth is None else lvl_depth - 1,
                      child.sample_time if child.sample_time.is_discrete else inherited)
                lines.append(f"{indent}}}")
                continue
            tname = "subsystem" if isinstance(child, Diagram) else type_label(child)
            ins = "|".join(f"<{_rec(p)}> {_rec(p)}" for p in child.input_ports)
            outs = "|".join(f"<{_rec(p)}> {_rec(p)}" for p in child.output_ports)
            mid = f"{_rec(name)}\\n{_rec(tname)}"
            label = "|".join(x for x in (f"{{{ins}}}" if ins else "", mid,
                                         f"{{{outs}}}" if outs else "") if x)
            color = node_color(child, palette, inherited)
            lines.append(f"{indent}{node_id(prefix, name)} [label=\"{{{label}}}\", "
                         f"fillcolor={_q(color)}];")
        for w in d.wires:
            lab = " ".join(x for x in (selection_label(w.src), selection_label(w.dst)) if x)
            attr = f" [label={_q(lab)}]" if lab else ""
            edges.append(f"  {ep_ids(d, prefix, w.src, 'out', lvl_depth)} -> "
                         f"{ep_ids(d, prefix, w.dst, 'in', lvl_depth)}{attr};")
        for name, e in d.exposed_inputs.items():
            for t in e.targets:
                edges.append(f"  {node_id(prefix, '@in.' + name)} -> "
                             f"{ep_ids(d, prefix, t, 'in', lvl_depth)};")
        for name, e in d.exposed_outputs.items():
            edges.append(f"  {ep_ids(d, prefix, e.source, 'out', lvl_depth)} -> "
                         f"{node_id(prefix, '@out.' + name)};")

    level(diagram, "", "  ", depth)
    return "\n".join([*lines, *edges, "}"]) + "\n"
