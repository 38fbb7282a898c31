"""Diagrams: named blocks, wires between their ports, and exposed ports for use as subsystems.

A :class:`Diagram` is a description only. ``build()`` flattens it (subsystems included),
checks it and returns a :class:`~blocksim.compile.CompiledModel` that can be simulated,
linearised or trimmed.

Wires are written ``"src.port -> dst.port"`` or given as two endpoint strings. An endpoint may
select elements of the (flattened) port: ``"plant.x[4]"``, ``"plant.x[0:3]"``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from blocksim.errors import DiagramError, suggest
from blocksim.model.block import Block
from blocksim.model.ports import Port, shape_str, shapes_compatible, units_compatible
from blocksim.model.sample import CONTINUOUS, SampleTime, check_method, parse_sample_time
from blocksim.model.selection import parse_selection

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\Z")
_ENDPOINT = re.compile(
    r"^\s*(?P<block>[A-Za-z_][A-Za-z0-9_]*)\.(?P<port>[A-Za-z_][A-Za-z0-9_]*)"
    r"\s*(?:\[\s*(?P<sel>[^\]]*)\])?\s*$"
)


@dataclass(frozen=True)
class Endpoint:
    """``block.port[sel]``: ``sel`` is ``None`` (whole port) or a tuple of flat indices."""

    block: str
    port: str
    sel: tuple[int, ...] | None = None
    text: str = ""

    def __str__(self) -> str:
        return self.text or f"{self.block}.{self.port}"


@dataclass(frozen=True)
class Wire:
    """One connection, with the text it was written as (for error messages)."""

    src: Endpoint
    dst: Endpoint
    where: str = ""

    def __str__(self) -> str:
        return f"{self.src} -> {self.dst}"


@dataclass
class ExposedInput:
    """A subsystem input: one outer port fanned out to internal destinations."""

    name: str
    targets: list[Endpoint]
    port: Port


@dataclass
class ExposedOutput:
    """A subsystem output: one internal source seen from outside."""

    name: str
    source: Endpoint
    port: Port


def parse_endpoint(text: str, where: str = "") -> Endpoint:
    """Parse ``block.port`` or ``block.port[sel]`` (selection resolved later)."""
    m = _ENDPOINT.match(text)
    if not m:
        raise DiagramError(
            f"{where + ': ' if where else ''}bad endpoint {text.strip()!r}: expected 'block.port' "
            "or 'block.port[index]'"
        )
    sel = m.group("sel")
    ep = Endpoint(m.group("block"), m.group("port"), None, text.strip())
    if sel is not None:
        # Keep the raw text; it is resolved against the port size in Diagram.connect.
        object.__setattr__(ep, "sel", sel)  # type: ignore[arg-type]
    return ep


def parse_wire(text: str, where: str = "") -> tuple[Endpoint, Endpoint]:
    """Parse ``"a.y -> b.u"``."""
    if text.count("->") != 1:
        raise DiagramError(
            f"{where + ': ' if where else ''}bad wire {text!r}: expected 'src.port -> dst.port'"
        )
    a, b = text.split("->")
    return parse_endpoint(a, where), parse_endpoint(b, where)


Node = Block  # a diagram child is a Block or a Diagram


@dataclass
class Diagram:
    """A named collection of blocks and sub-diagrams, the wires between them, exposed ports."""

    name: str = "diagram"
    blocks: dict[str, Block | Diagram] = field(default_factory=dict)
    wires: list[Wire] = field(default_factory=list)
    exposed_inputs: dict[str, ExposedInput] = field(default_factory=dict)
    exposed_outputs: dict[str, ExposedOutput] = field(default_factory=dict)
    #: Where the diagram came from (a file path), used in error messages.
    source: str = ""
    #: Free-form metadata (solver settings, layout, logging) carried by diagram files.
    meta: dict = field(default_factory=dict)
    #: A subsystem run at a sample time (a digital implementation: its inputs sampled, its
    #: continuous states advanced once per period by ``sample_method``, its outputs held);
    #: see :meth:`run_at`. Continuous (the default): an ordinary subsystem.
    sample_time: SampleTime = CONTINUOUS
    sample_method: str = "rk4"

    def run_at(self, sample_time: SampleTime | Any, method: str = "rk4") -> Diagram:
        """Run this (sub)diagram at ``sample_time`` (a :class:`SampleTime`, a period, or
        ``[period, offset]``) with the fixed-step ``method`` (``"rk4"`` or ``"euler"``);
        returns the diagram."""
        self.sample_time = parse_sample_time(sample_time, self.where())
        self.sample_method = check_method(method, self.where())
        return self

    # -- building ----------------------------------------------------------------------------
    def add(self, name: str, block: Block | Diagram) -> Block | Diagram:
        """Add ``block`` under ``name`` (unique in this diagram); returns it."""
        if not isinstance(name, str) or not _NAME.match(name):
            raise DiagramError(f"{self.where()}: block name {name!r} is not an identifier "
                               "(letters, digits, _; not starting with a digit)")
        if name in self.blocks:
            raise DiagramError(f"{self.where()}: duplicate block name {name!r}")
        if not isinstance(block, (Block, Diagram)):
            raise DiagramError(f"{self.where()}: {name!r} is a {type(block).__name__}, "
                               "not a Block or Diagram")
        self.blocks[name] = block
        return block

    def connect(self, src: str, dst: str | None = None, *, where: str = "") -> Wire:
        """Wire ``src`` to ``dst``: ``connect("a.y", "b.u")`` or ``connect("a.y -> b.u")``."""
        where = where or self.where()
        if dst is None:
            s, d = parse_wire(src, where)
        else:
            s, d = parse_endpoint(src, where), parse_endpoint(dst, where)
        label = f"{where}: wire '{s} -> {d}'"
        sport = self._port_of(s, "output", label)
        dport = self._port_of(d, "input", label)
        s = self._resolve_sel(s, sport, label)
        d = self._resolve_sel(d, dport, label)
        ssize = len(s.sel) if s.sel is not None else sport.size
        dsize = len(d.sel) if d.sel is not None else dport.size
        sshape = (ssize,) if s.sel is not None and ssize > 1 else (() if s.sel else sport.shape)
        dshape = (dsize,) if d.sel is not None and dsize > 1 else (() if d.sel else dport.shape)
        if not shapes_compatible(sshape, dshape):
            if ssize == dsize:
                hint = (f"; both have {ssize} elements: to wire them element by element "
                        f"write '{s.block}.{s.port}[0:{ssize}] -> {d.block}.{d.port}[0:{dsize}]'")
            elif ssize > dsize:
                hint = f"; select elements (e.g. '{s.block}.{s.port}[0:{dsize}]')"
            else:
                hint = "; the source is smaller than the destination: change a port shape"
            raise DiagramError(
                f"{label}: shape mismatch: source {s} is {shape_str(sshape)}, destination {d} "
                f"is {shape_str(dshape)}{hint}"
            )
        if sport.dtype != dport.dtype:
            raise DiagramError(f"{label}: dtype mismatch: source {s} is {sport.dtype}, "
                               f"destination {d} is {dport.dtype}")
        if not units_compatible(sport.unit, dport.unit):
            raise DiagramError(f"{label}: unit mismatch: source {s} is in {sport.unit!r}, "
                               f"destination {d} expects {dport.unit!r}")
        w = Wire(s, d, where)
        self.wires.append(w)
        return w

    def connect_all(self, wires: Iterable[str]) -> None:
        """Connect each ``"a.y -> b.u"`` string."""
        for w in wires:
            self.connect(w)

    def expose_input(self, name: str, targets: str | Sequence[str], port: Port | None = None
                     ) -> None:
        """Make ``name`` an input of this diagram, driving every endpoint in ``targets``."""
        if not _NAME.match(name):
            raise DiagramError(f"{self.where()}: input name {name!r} is not an identifier")
        if name in self.exposed_inputs:
            raise DiagramError(f"{self.where()}: input {name!r} exposed twice")
        if isinstance(targets, str):
            targets = [targets]
        if not targets:
            raise DiagramError(f"{self.where()}: input {name!r} drives nothing")
        eps = []
        label = f"{self.where()}: exposed input {name!r}"
        for t in targets:
            ep = parse_endpoint(t, label)
            dport = self._port_of(ep, "input", label)
            ep = self._resolve_sel(ep, dport, label)
            shape = dport.shape if ep.sel is None else (
                (len(ep.sel),) if len(ep.sel) > 1 else ())
            if port is None:
                port = Port(shape, dport.dtype, dport.unit)
            elif not shapes_compatible(port.shape, shape):
                raise DiagramError(f"{label}: target {ep} is {shape_str(shape)} but the input is "
                                   f"{shape_str(port.shape)}")
            eps.append(ep)
        assert port is not None
        self.exposed_inputs[name] = ExposedInput(name, eps, port)

    def expose_output(self, name: str, source: str, port: Port | None = None) -> None:
        """Make internal output ``source`` visible as output ``name`` of this diagram."""
        if not _NAME.match(name):
            raise DiagramError(f"{self.where()}: output name {name!r} is not an identifier")
        if name in self.exposed_outputs:
            raise DiagramError(f"{self.where()}: output {name!r} exposed twice")
        label = f"{self.where()}: exposed output {name!r}"
        ep = parse_endpoint(source, label)
        sport = self._port_of(ep, "output", label)
        ep = self._resolve_sel(ep, sport, label)
        shape = sport.shape if ep.sel is None else ((len(ep.sel),) if len(ep.sel) > 1 else ())
        self.exposed_outputs[name] = ExposedOutput(
            name, ep, port or Port(shape, sport.dtype, sport.unit, reads=None))

    # -- views used when this diagram is a subsystem ----------------------------------------
    @property
    def input_ports(self) -> dict[str, Port]:
        """Exposed inputs, as ports."""
        return {k: v.port for k, v in self.exposed_inputs.items()}

    @property
    def output_ports(self) -> dict[str, Port]:
        """Exposed outputs, as ports."""
        return {k: v.port for k, v in self.exposed_outputs.items()}

    def build(self, **kwargs) -> CompiledModel:  # noqa: F821  (forward reference)
        """Flatten, check and compile; see :func:`blocksim.compile.compile_diagram`."""
        from blocksim.compile import compile_diagram

        return compile_diagram(self, **kwargs)

    # -- helpers ------------------------------------------------------------------------------
    def where(self) -> str:
        return f"{self.source}: diagram '{self.name}'" if self.source else f"diagram '{self.name}'"

    def _port_of(self, ep: Endpoint, kind: str, label: str) -> Port:
        if ep.block not in self.blocks:
            raise DiagramError(f"{label}: unknown block {ep.block!r}" + suggest(ep.block,
                                                                                self.blocks))
        blk = self.blocks[ep.block]
        ports = blk.output_ports if kind == "output" else blk.input_ports
        if ep.port not in ports:
            other = blk.input_ports if kind == "output" else blk.output_ports
            hint = ""
            if ep.port in other:
                hint = f" ({ep.port!r} is an {'input' if kind == 'output' else 'output'} port)"
            else:
                hint = suggest(ep.port, ports)
            kind_name = type(blk).__name__ if isinstance(blk, Block) else "subsystem"
            raise DiagramError(f"{label}: block {ep.block!r} ({kind_name}) has no {kind} "
                               f"port {ep.port!r}{hint}")
        return ports[ep.port]

    @staticmethod
    def _resolve_sel(ep: Endpoint, port: Port, label: str) -> Endpoint:
        if ep.sel is None or isinstance(ep.sel, tuple):
            return ep
        idx = parse_selection(ep.sel, port.size, f"{label}: {ep.block}.{ep.port}")  # type: ignore[arg-type]
        return Endpoint(ep.block, ep.port, idx, ep.text)
