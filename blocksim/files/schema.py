"""What a diagram file may contain: its tables and keys, and checks of their values.

The structural checks that need no building: the ``[solver]`` table (read into
:class:`~blocksim.run.settings.RunSettings`),
``[parameters]`` tables, ``[layout]`` positions and ``wires`` lists. The tables themselves are
walked by :class:`~blocksim.files.loader.DiagramFile` (top level) and
:class:`~blocksim.files.builder.Builder` (blocks, subsystems, wires).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from blocksim.errors import suggest
from blocksim.files.document import IDENT, FileContext
from blocksim.files.kinds import AnyKind, Mismatch, describe_value
from blocksim.run.settings import (
    FILE_KEYS,
    SOLVERS,
    RunSettings,
    SettingError,
    from_file_keys,
)

#: Version of the file format this loader reads (``[diagram] format = 1``).
FORMAT_VERSION = 1

#: Top-level tables and keys of a diagram file.
TOP_KEYS = ("wires", "diagram", "parameters", "parameter_sets", "blocks", "inputs", "outputs",
            "subsystems", "solver", "log", "layout", "run")
#: Keys of a ``[subsystems.<name>]`` definition.
DEF_KEYS = ("description", "wires", "parameters", "blocks", "inputs", "outputs", "layout")
#: Keys of ``[diagram]``.
DIAGRAM_KEYS = ("name", "description", "format")
#: Keys of ``[solver]``: the run settings (:data:`~blocksim.run.settings.FILE_KEYS`).
SOLVER_KEYS = FILE_KEYS
#: Keys of a ``type = "subsystem"`` block.
SUBSYSTEM_KEYS = ("type", "file", "use", "parameters", "parameter_set", "sample_time", "method")

#: Added to messages about a key named ``wires`` that TOML put into the table above it.
WIRES_HINT = ("; TOML puts every key after a [table] header into that table, so the "
              "top-level 'wires = [...]' must come before the first [table] header of the file")


def check_solver(table: Mapping[str, Any], ctx: FileContext, path: tuple[str, ...]
                 ) -> RunSettings:
    """The :class:`~blocksim.run.settings.RunSettings` of a ``[solver]`` table, every value
    checked: types here, then :meth:`RunSettings.check` (finiteness, positivity and, when
    ``t_end`` is set, the steps and samples the settings imply against their limits); an
    error points at the line of the key it names."""
    s: dict[str, Any] = {}
    for key, v in table.items():
        if key not in SOLVER_KEYS:
            hint = WIRES_HINT if key == "wires" else ""
            raise ctx.error(f"unknown solver setting {key!r}" + suggest(key, SOLVER_KEYS)
                            + hint, path, key)
        if key == "method":
            if not isinstance(v, str) or v not in SOLVERS:
                got = repr(v) if isinstance(v, str) else describe_value(v)
                hint = suggest(v, SOLVERS) if isinstance(v, str) else ""
                raise ctx.error(f"unknown solver method {got}{hint}; choose one of "
                                f"{', '.join(SOLVERS)}", path, key)
            s[key] = v
        elif key == "breakpoints":
            if not isinstance(v, list) or not all(map(is_finite_number, v)):
                raise ctx.error("breakpoints must be a list of finite numbers (times in s), got "
                                + describe_value(v), path, key)
            s[key] = [float(b) for b in v]
        else:
            if not is_number(v):
                raise ctx.error(f"{key} must be a number, got {describe_value(v)}",
                                path, key)
            try:
                # a count stays a whole number (max_rhs); RunSettings.check() judges it
                s[key] = v if key == "max_rhs" and isinstance(v, int) else float(v)
            except OverflowError:
                raise ctx.error(f"{key} must be finite, got an integer of {len(str(v))} digits",
                                path, key) from None
    settings = from_file_keys(s)
    try:
        settings.check(horizon=False)
    except SettingError as e:
        key = "method" if e.setting == "solver" else e.setting
        raise ctx.error(str(e), path, key if key in table else None) from None
    return settings


def is_number(v: Any) -> bool:
    """An int or float that is not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_finite_number(v: Any) -> bool:
    """A number (not a bool) that converts to a finite float (huge integers do not)."""
    if not is_number(v):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def has_refs(table: Mapping[str, Any]) -> bool:
    """Whether any string value of ``table`` holds a ``${...}`` reference."""
    return any(isinstance(v, str) and "${" in v for v in table.values())


def check_param_table(table: Any, ctx: FileContext, path: tuple[str, ...]) -> None:
    """A ``[parameters]`` table: identifiers for names, plain TOML values."""
    if not isinstance(table, dict):
        raise ctx.error("parameters must be a table", path)
    for k, v in table.items():
        if not IDENT.fullmatch(k):
            raise ctx.error(f"parameter name {k!r} is not an identifier", path, k)
        if k == "wires":
            raise ctx.error("'wires' is not a parameter name" + WIRES_HINT, path, k)
        try:
            AnyKind().convert(v)
        except Mismatch as e:
            raise ctx.error(f"parameter {k!r}: expected {e}", path, k) from None


def check_layout(layout: dict, doc: Mapping[str, Any], ctx: FileContext, path: tuple[str, ...]
                 ) -> None:
    """A ``[layout]`` table: ``name = [column, row]`` for blocks, inputs and outputs of ``doc``."""
    names = [*doc.get("blocks", {}), *doc.get("inputs", {}), *doc.get("outputs", {})]
    for k, v in layout.items():
        if k not in names:
            hint = WIRES_HINT if k == "wires" else ""
            raise ctx.error(f"layout names {k!r}, which is not a block, input or output of "
                            "this diagram" + suggest(k, names) + hint, path, k)
        if not (isinstance(v, list) and len(v) == 2 and all(map(is_finite_number, v))):
            raise ctx.error(f"layout position of {k!r} must be [column, row] (two numbers), got "
                            f"{describe_value(v)}", path, k)


def check_wire_list(wires: Any, ctx: FileContext, path: tuple[str, ...]) -> None:
    """``wires`` is a list of strings (their syntax is checked when they are connected)."""
    if not isinstance(wires, list):
        raise ctx.error("wires must be a list of strings \"src.port -> dst.port\", got "
                        f"{describe_value(wires)}", path, "wires")
    for i, w in enumerate(wires):
        if not isinstance(w, str):
            raise ctx.error(f"wire {i + 1} must be a string \"src.port -> dst.port\", got "
                            f"{describe_value(w)}", path, "wires")
