"""Building diagrams from checked diagram-file tables: blocks, wires, exposed ports.

:class:`Builder` builds one diagram tree for :meth:`DiagramFile.diagram
<blocksim.files.loader.DiagramFile.diagram>`: each definition (the file's root or a
``[subsystems.<name>]`` table) gets its blocks created through the registry with ``${}``
references resolved, its wires connected (each message names the wire and its line), its
``[inputs]``/``[outputs]`` exposed, and every input checked to be driven exactly once.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from blocksim.errors import DiagramError, suggest
from blocksim.files import registry
from blocksim.files.blocktypes import ParameterError
from blocksim.files.datafiles import data_files_of
from blocksim.files.document import IDENT, table_name
from blocksim.files.errors import DiagramFileError, relocate
from blocksim.files.kinds import describe_value
from blocksim.files.limits import MAX_BLOCKS, ExpansionBudget
from blocksim.files.references import Scope
from blocksim.files.schema import WIRES_HINT, check_layout, check_wire_list
from blocksim.files.subsystems import AnyDiagramFile, SubsystemBuilder, real_path
from blocksim.model.block import Block
from blocksim.model.diagram import Diagram


class Builder(SubsystemBuilder):
    """Builds one diagram tree; remembers the files open above (for cycles) and parsed files."""

    def __init__(self) -> None:
        self.cache: dict[Path, Any] = {}
        #: What ``${}`` substitution may still produce in this build.
        self.budget = ExpansionBudget()
        #: Subsystems open above the one being built.
        self.depth = 0
        #: Blocks and subsystems built so far (at most :data:`MAX_BLOCKS`).
        self.n_blocks = 0

    def file_diagram(self, f: AnyDiagramFile, values: dict[str, Any], overrides: dict[str, Any],
                     stack: list[tuple[Path, str]]) -> Diagram:
        """The diagram of file ``f`` with parameter ``values`` (``stack``: the files above)."""
        key = real_path(f.path) if f.path is not None else None
        chain = [*stack, (key, f.source)] if key is not None else stack
        d = self.definition(f, (), f.doc, values, overrides, f.name, chain, [])
        d.source = f.source
        return d

    def definition(self, f: AnyDiagramFile, path: tuple[str, ...], table: Mapping[str, Any],
                   values: dict[str, Any], overrides: dict[str, Any], name: str,
                   files: list[tuple[Path, str]], uses: list[str]) -> Diagram:
        """One diagram definition: the file's root (path ``()``) or ``[subsystems.<name>]``."""
        ctx = f.context
        scope = Scope(values, ctx, self.budget)
        d = Diagram(name)
        d.source = f.source
        blocks = table.get("blocks", {})
        if not isinstance(blocks, dict):
            raise ctx.error("blocks must be a table of [blocks.<name>] tables", path, "blocks")
        # Overrides "blk.param" / "sub.x.y" are checked against this definition's blocks.
        per_block: dict[str, dict[str, Any]] = {}
        for k, v in overrides.items():
            if "." not in k:
                continue
            head, _, rest = k.partition(".")
            if head not in blocks:
                raise ctx.error(f"override {k!r}: no block {head!r}" + suggest(head, blocks),
                                path)
            per_block.setdefault(head, {})[rest] = v
        for bname, btable in blocks.items():
            bpath = (*path, "blocks", bname)
            if not isinstance(btable, dict):
                raise ctx.error(f"block {bname!r} must be a table with a 'type' key, got "
                                f"{describe_value(btable)}", bpath)
            if not IDENT.fullmatch(bname):
                raise ctx.error(f"block name {bname!r} is not an identifier (letters, digits, "
                                "_; not starting with a digit)", bpath)
            self.n_blocks += 1
            if self.n_blocks > MAX_BLOCKS:
                raise ctx.error(f"the diagram has more than the limit of {MAX_BLOCKS} blocks "
                                "and subsystems (all levels together)", bpath)
            child = self.block(f, bpath, bname, btable, scope, per_block.get(bname, {}), files,
                               uses)
            try:
                d.add(bname, child)
            except DiagramError as e:
                raise ctx.wrap(e, bpath) from None
        wires = table.get("wires", [])
        check_wire_list(wires, ctx, path)
        wire_path = path if path else ()
        seen: dict[str, int] = {}
        wire_lines: dict[int, int | None] = {}
        start = ctx.lines.key(path, "wires")
        for i, w in enumerate(wires):
            nth = seen.get(w, 0)
            seen[w] = nth + 1
            ln = ctx.lines.string(w, nth, after=start)
            wire_lines[i] = None if ln is None else ln + 1
            label = f"{table_name(wire_path) + ' ' if wire_path else ''}wire {i + 1}"
            loc = f"{f.source}: {label}" + (f" (line {wire_lines[i]})" if wire_lines[i] else "")
            try:
                d.connect(w, where=loc)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=wire_lines[i]) from None
        self.exposed(f, d, path, table, scope)
        _check_driven(d, f, path, blocks)
        layout = table.get("layout", {}) if path else f.layout
        if path:
            if not isinstance(layout, dict):
                raise ctx.error("layout must be a table", (*path, "layout"))
            check_layout(layout, table, ctx, (*path, "layout"))
        d.meta["layout"] = layout
        return d

    def exposed(self, f: AnyDiagramFile, d: Diagram, path: tuple[str, ...],
                table: Mapping[str, Any], scope: Scope) -> None:
        """Expose the definition's ``[inputs]`` and ``[outputs]`` on ``d``."""
        ctx = f.context
        ins = table.get("inputs", {})
        outs = table.get("outputs", {})
        for key, val in (("inputs", ins), ("outputs", outs)):
            if not isinstance(val, dict):
                raise ctx.error(f"{key} must be a table of names", path, key)
        for name, targets in ins.items():
            ipath = (*path, "inputs")
            if isinstance(targets, str):
                targets = [targets]
            if not isinstance(targets, list) or not targets or not all(
                    isinstance(t, str) for t in targets):
                hint = WIRES_HINT if name == "wires" else ""
                raise ctx.error(f"input {name!r} must be an endpoint \"blk.port\" or a list of "
                                f"them, got {describe_value(targets)}{hint}",
                                ipath, name)
            if not path and name in d.blocks:
                raise ctx.error(f"input {name!r} has the same name as a block", ipath, name)
            loc, ln = ctx.where(ipath, name)
            try:
                d.expose_input(name, targets)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=ln) from None
        for name, src in outs.items():
            opath = (*path, "outputs")
            if not isinstance(src, str):
                hint = WIRES_HINT if name == "wires" else ""
                raise ctx.error(f"output {name!r} must be one endpoint \"blk.port\", got "
                                f"{describe_value(src)}{hint}", opath, name)
            loc, ln = ctx.where(opath, name)
            try:
                d.expose_output(name, src)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=ln) from None

    def block(self, f: AnyDiagramFile, bpath: tuple[str, ...], bname: str, btable: dict,
              scope: Scope, overrides: dict[str, Any], files: list[tuple[Path, str]],
              uses: list[str]) -> Block | Diagram:
        """One ``[blocks.<name>]`` table: a registered block type, or a subsystem."""
        ctx = f.context
        if "type" not in btable:
            raise ctx.error(f"block {bname!r} has no 'type' (e.g. type = \"Gain\", or "
                            "type = \"subsystem\" with file = \"...\")", bpath)
        tname = btable["type"]
        if not isinstance(tname, str):
            raise ctx.error(f"type must be a string, got {describe_value(tname)}",
                            bpath, "type")
        if tname == registry.SUBSYSTEM:
            return self.subsystem(f, bpath, bname, btable, scope, overrides, files, uses)
        try:
            bt = registry.get_block_type(tname)
        except DiagramError as e:
            raise ctx.wrap(e, bpath, "type") from None
        params = {k: v for k, v in btable.items() if k != "type"}
        for k, v in overrides.items():
            if "." in k or (k not in bt.params and not bt.var_keyword):
                raise ctx.error(f"override '{bname}.{k}': {bt.name} block {bname!r} has no "
                                f"parameter {k!r}" + suggest(k, bt.params), bpath)
            params[k] = v
        if "wires" in params and "wires" not in bt.params and not bt.var_keyword:
            raise ctx.error(f"{bt.name} has no parameter 'wires'" + WIRES_HINT, bpath, "wires")
        resolved = {k: scope.resolve(v, bpath, k) for k, v in params.items()}
        head = f"block {bname!r} ({bt.name})"
        try:
            bt.convert(resolved)
        except ParameterError as e:
            key = e.param if e.param in resolved else None
            raise ctx.error(f"{head}: {e.detail}", bpath, key) from None
        loc, ln = ctx.where(bpath)
        try:
            with data_files_of(f):  # data files (tables, series) by this file's folder rules
                obj = bt.create(resolved, f"{loc}: {head}")
        except DiagramError as e:
            raise relocate(e, f"{loc}: {head}", file=f.source, line=ln) from None
        if isinstance(obj, Diagram):
            obj.meta.setdefault("block_type", {"type": bt.name, "params": resolved})
        return obj


def _elements(sel: Any, size: int) -> range | tuple[int, ...]:
    return range(size) if sel is None else sel


def _check_driven(d: Diagram, f: AnyDiagramFile, path: tuple[str, ...], blocks: Mapping) -> None:
    """Each input element of each child is driven exactly once within this definition.

    The engine checks this too, on the flattened model; checking here, per file, is what lets
    the message point at the file, table and line of the block (and of both wires).
    """
    ctx = f.context
    driven: dict[tuple[str, str, int], str] = {}
    for w in d.wires:
        port = d.blocks[w.dst.block].input_ports[w.dst.port]
        for e in _elements(w.dst.sel, port.size):
            k = (w.dst.block, w.dst.port, e)
            if k in driven:
                sel = "" if port.size == 1 else f"[{e}]"
                raise DiagramFileError(f"{w.where}: input {w.dst.block}.{w.dst.port}{sel} is "
                                       f"driven twice: by {driven[k]} and by wire '{w}'",
                                       file=f.source)
            driven[k] = f"wire '{w}' ({w.where.split(': ', 1)[-1]})"
    for name, exp in d.exposed_inputs.items():
        for ep in exp.targets:
            port = d.blocks[ep.block].input_ports[ep.port]
            for e in _elements(ep.sel, port.size):
                k = (ep.block, ep.port, e)
                loc, ln = ctx.where((*path, "inputs"), name)
                if k in driven:
                    sel = "" if port.size == 1 else f"[{e}]"
                    raise DiagramFileError(f"{loc}: input {ep.block}.{ep.port}{sel} is driven "
                                           f"twice: by {driven[k]} and by exposed input "
                                           f"{name!r}", file=f.source, line=ln)
                driven[k] = f"exposed input {name!r}"
    missing: list[str] = []
    first_line: int | None = None
    for bname, child in d.blocks.items():
        for pname, port in child.input_ports.items():
            free = [e for e in range(port.size) if (bname, pname, e) not in driven]
            if not free:
                continue
            ln = ctx.line((*path, "blocks", bname))
            first_line = first_line or ln
            sel = "" if len(free) == port.size else "[" + ",".join(map(str, free)) + "]"
            kind = (registry.type_name_of(child) or type(child).__name__
                    if isinstance(child, Block) else "subsystem")
            missing.append(f"{bname}.{pname}{sel} (block {bname!r}, {kind}"
                           + (f", line {ln}" if ln else "") + ")")
    if missing:
        what = "input is" if len(missing) == 1 else "inputs are"
        where = f"{f.source}: {table_name(path) + ': ' if path else ''}"
        raise DiagramFileError(f"{where}unconnected {what} not driven by any wire: "
                               + "; ".join(missing)
                               + ". Add a wire such as \"src.y -> "
                               + missing[0].split(" ")[0].split("[")[0]
                               + "\", or list the port in [inputs]",
                               file=f.source, line=first_line)
