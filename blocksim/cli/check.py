"""``blocksim check``, ``blocksim graph`` and ``blocksim types``: look at files and block types."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from blocksim.cli.common import EXIT_OK, UsageError, load_spec, overrides_of, safe_name


def cmd_check(args: argparse.Namespace) -> int:
    """Load, build and check; print a one-line summary."""
    spec = load_spec(args)
    overrides = overrides_of(args)
    d, model = spec.compile(args.param_set, overrides)
    settings = spec.solver_settings(args.param_set, overrides)
    n_wires = len(_all_wires(d))
    horizon = f", t_end = {settings.t_end:g} s" if settings.t_end is not None else ""
    runner = f", runner {spec.runner}" if spec.runner else ""
    print(f"{spec.source}: ok: {model.summary()}; {n_wires} wires; "
          f"solver {settings.describe()}{horizon}{runner}")
    for line in rate_lines(model):
        print(line)
    return EXIT_OK


def rate_lines(model: Any) -> list[str]:
    """Each block's rate, one line per rate: ``  discrete (period 0.01 s, offset 0 s):
    sensor, ...``; nothing for a diagram without sample times (every block continuous: the
    summary line stays the whole output)."""
    lay = model.layout
    groups: dict[str, list[str]] = {}
    for li, name in enumerate(lay.leaves):
        if name in model.inputs:
            continue
        rate = lay.leaf_rate[li].describe()
        if lay.leaf_group[li]:
            rate += f", sampled subsystem '{lay.leaf_group[li]}'"
        groups.setdefault(rate, []).append(name)
    if list(groups) in ([], ["continuous"]):
        return []
    return [f"  {rate}: {', '.join(names)}" for rate, names in groups.items()]


def _all_wires(d: Any) -> list:
    from blocksim.model.diagram import Diagram

    out = list(d.wires)
    for child in d.blocks.values():
        if isinstance(child, Diagram):
            out += _all_wires(child)
    return out



def cmd_graph(args: argparse.Namespace) -> int:
    """Draw the diagram (DOT text, or PNG/SVG/PDF through matplotlib)."""
    from blocksim.drawing import write_graph

    spec = load_spec(args)
    overrides = overrides_of(args)
    d, _ = spec.compile(args.param_set, overrides)
    out = Path(args.output) if args.output else (
        Path("out") / safe_name(spec.name, f"{spec.source}: [diagram] name") / "diagram.png")
    if out.suffix.lower() not in (".png", ".svg", ".pdf", ".dot", ".gv"):
        raise UsageError(f"-o {out}: the file name must end in .png, .svg, .pdf or .dot")
    if args.depth is not None and args.depth < 0:
        raise UsageError("--depth must be 0 or more")
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        write_graph(d, out, depth=args.depth, engine=args.engine)
    except FileNotFoundError as e:
        raise UsageError(str(e)) from None
    print(f"{spec.source}: drew {len(d.blocks)} top-level blocks -> {out}")
    return EXIT_OK


def cmd_types(args: argparse.Namespace) -> int:
    """List registered block types (and runners), or describe some of them."""
    from blocksim.files import registry

    types = registry.block_types()
    if getattr(args, "doc", None):
        from blocksim.files.catalogue import block_entry

        print("\n".join(block_entry(name) for name in args.doc), end="")
        return EXIT_OK
    if args.names:
        for name in args.names:
            print(registry.get_block_type(name).describe())
        return EXIT_OK
    for name, bt in types.items():
        print(f"{name:<20} {bt.doc}  [{bt.origin}]")
    rs = registry.runners()
    if rs:
        print("\nrunners:")
        for name, r in rs.items():
            print(f"{name:<20} {r.doc}  [{r.origin}]")
    for label, err in registry.plugin_errors().items():
        print(f"\nplugin {label} failed to load: {err}")
    return EXIT_OK
