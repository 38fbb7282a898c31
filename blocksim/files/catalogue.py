"""The block catalogue (``docs/blocks.md``): one Markdown entry per registered block type.

An entry is made from the registry alone: the block class's docstring (its first line is the
maths in one line), its ports as an instance built with the default parameters declares them
(shape, unit, direct feedthrough; a factory whose defaults do not build may name example
parameters in a ``catalogue_example`` dict) and its parameters from the factory's signature (kind,
default). A newly registered type therefore appears by registering; ``blocksim types --doc
NAME`` prints one entry, and ``python -m blocksim.files.catalogue docs/blocks.md`` rewrites
the catalogue of the built-in types (a test checks it is in sync).
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Sequence

from blocksim.files.blocktypes import BlockType
from blocksim.files.registry import block_types, get_block_type
from blocksim.model.ports import Port, shape_str

HEADER = """# Block catalogue

Every block type blocksim registers for diagram files, generated from the registry (the block
classes' docstrings, port declarations and constructor signatures) by
`python -m blocksim.files.catalogue docs/blocks.md`; `tests/library/test_catalogue.py` checks
that this file is in sync. `blocksim types --doc NAME` prints one entry, also for block types
of plugins. Ports are those of the block built with its default parameters (or the example
parameters named); where the parameters change them (sizes, units) the text says how.

Data files (`file = "..."` of the lookup tables and `FromFile`) are CSV or `.npz` files,
resolved relative to the diagram file that names them; like subsystem files they must stay
inside the top diagram's folder tree unless the command is given `--allow-path DIR`. A 1-D
table or a time series is a CSV of rows (breakpoint or time, then values; an optional header
line), a 2-D table a CSV whose first row holds the second input's breakpoints and whose first
column the first input's; `.npz` files hold `breakpoints` (or `breakpoints1` ...
`breakpointsN`) and `values`, or `t` and `y`.
"""


def _docstring_markdown(doc: str) -> list[str]:
    """A docstring as Markdown: ``::`` literal blocks fenced, double backquotes single."""
    out: list[str] = []
    lines = inspect.cleandoc(doc).splitlines()
    k = 0
    while k < len(lines):
        line = lines[k].replace("``", "`")
        if line.rstrip().endswith("::"):
            out.append(line.rstrip()[:-1])
            k += 1
            block: list[str] = []
            while k < len(lines) and (not lines[k].strip() or lines[k].startswith(" ")):
                block.append(lines[k])
                k += 1
            while block and not block[-1].strip():
                block.pop()
            body = inspect.cleandoc("\n".join(block)).splitlines()
            out += ["", "```text", *body, "```", ""]
            continue
        out.append(line)
        k += 1
    return out


def _example(bt: BlockType) -> tuple[object | None, dict]:
    """The block built with its default parameters, or with the factory's
    ``catalogue_example`` (a dict of parameters) where it declares one; ``None`` if neither
    builds."""
    example = dict(getattr(bt.factory, "catalogue_example", None) or {})
    if any(p.required and p.name not in example for p in bt.params.values()):
        return None, example
    try:
        return bt.factory(**example), example
    except Exception:  # noqa: BLE001 - a type whose defaults do not build: no port table
        return None, example


def _port_row(name: str, kind: str, port: Port, reads: Sequence[str] | None) -> str:
    unit = f"`{port.unit}`" if port.unit else "-"
    feed = "" if reads is None else (", ".join(f"`{r}`" for r in reads) or "none")
    return f"| `{name}` | {kind} | {shape_str(port.shape)} | {unit} | {feed} |"


def block_entry(name: str) -> str:
    """The Markdown entry of registered block type ``name``."""
    bt = get_block_type(name)
    factory = bt.factory
    doc = factory.__doc__ if isinstance(factory, type) else getattr(factory, "__doc__", None)
    lines = [f"## {name}", ""]
    lines += _docstring_markdown(doc or bt.doc or "(no description)")
    block, example = _example(bt)
    lines.append("")
    if block is not None and hasattr(block, "input_ports"):
        if example:
            given = ", ".join(f"`{k} = {v!r}`" for k, v in example.items())
            lines += [f"Ports, with {given}:", ""]
        lines += ["| port | direction | shape | unit | reads directly |",
                  "|---|---|---|---|---|"]
        for pname, port in block.input_ports.items():
            lines.append(_port_row(pname, "in", port, None))
        for pname, port in block.output_ports.items():
            lines.append(_port_row(pname, "out", port, block.reads(pname)))
        if getattr(block, "n_states", 0):
            lines += ["", f"States: {', '.join(f'`{s}`' for s in block.state_names)}."]
    else:
        lines.append("Ports: they depend on the parameters (see above).")
    units = [p for p in bt.params if p == "unit" or p.startswith("unit_")]
    if units:
        lines += ["", "Units: set by " + ", ".join(f"`{u}`" for u in units) + "."]
    if bt.params:
        lines += ["", "| parameter | kind | default |", "|---|---|---|"]
        for p in bt.params.values():
            default = "required" if p.required else f"`{p.default!r}`"
            lines.append(f"| `{p.name}` | {p.kind} | {default} |")
    if bt.var_keyword:
        lines += ["", "Further parameters are accepted."]
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


def render_catalogue(origin: str = "blocksim") -> str:
    """The catalogue of the block types registered by ``origin`` (default: blocksim's own)."""
    names = [n for n, bt in block_types().items() if bt.origin == origin]
    index = ", ".join(f"[{n}](#{n.lower().replace('.', '')})" for n in names)
    parts = [HEADER, f"{len(names)} block types: {index}.\n"]
    parts += [block_entry(n) for n in names]
    return "\n".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m blocksim.files.catalogue [OUT.md]``: write (or print) the catalogue."""
    args = list(sys.argv[1:] if argv is None else argv)
    text = render_catalogue()
    if args:
        with open(args[0], "w", encoding="utf-8") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
