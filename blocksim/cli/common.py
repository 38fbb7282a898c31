"""What the commands share: exit codes, the usage error, reading the diagram file and --set."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

EXIT_OK, EXIT_SIM, EXIT_INPUT, EXIT_INTERRUPT = 0, 1, 2, 130


class UsageError(Exception):
    """A bad command-line argument (exit code 2)."""



def load_spec(args: argparse.Namespace) -> Any:
    """The :class:`~blocksim.files.DiagramFile` named by ``args.file`` (read and checked;
    subsystem files may also come from the ``--allow-path`` folders)."""
    from blocksim.files import load_file

    return load_file(args.file, allow_paths=getattr(args, "allow_path", None) or ())


def overrides_of(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--set NAME=VALUE`` values of ``args``, as ``{name: value}``."""
    from blocksim.files import parse_assignment

    out: dict[str, Any] = {}
    for item in getattr(args, "set", None) or []:
        name, value = parse_assignment(item)
        out[name] = value
    return out


def float_arg(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def count_arg(text: str) -> int:
    """An argparse type: a whole number of at least 1 (``1000000`` or ``1e6``)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v.is_integer() and v >= 1):
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of at least 1")
    return int(v)


def safe_name(name: str, what: str = "[diagram] name") -> str:
    """``name`` as one safe folder name (:func:`blocksim.run.outputs.safe_path_component`:
    unsafe characters become ``_``; empty names and names starting with ``.`` are refused)."""
    from blocksim.run.outputs import safe_path_component

    return safe_path_component(name, what)


def split_names(items: Sequence[str]) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]``."""
    return [n.strip() for item in items for n in item.split(",") if n.strip()]

