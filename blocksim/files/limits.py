"""The resource limits of a diagram file, and the checks that enforce them cheaply.

A diagram file is data, but data can still be made expensive: nested 500 deep, a string
doubled through 30 ``${}`` references, 400 subsystem files in a chain. Every such case is
refused with a :class:`~blocksim.files.errors.DiagramFileError` naming the file and, where
known, the line, before the expensive work is done. The limits are named here (and listed in
``docs/diagram-format.md``):

* :data:`MAX_FILE_BYTES` — the size of one file;
* :data:`MAX_NESTING` — arrays, inline tables and tables nested in one another;
* :data:`MAX_REFERENCE_DEPTH` — ``${}`` references chained through ``[parameters]``;
* :data:`MAX_EXPANDED_SIZE` — the size of one value once its references are substituted;
* :data:`MAX_TOTAL_EXPANSION` — everything substituted while building one diagram;
* :data:`MAX_SUBSYSTEM_DEPTH` — subsystems (files and definitions) nested in one another;
* :data:`MAX_SUBSYSTEM_FILES` — distinct subsystem files read for one diagram;
* :data:`MAX_BLOCKS` — block and subsystem instances built for one diagram.

Sizes count characters of strings and elements of arrays and tables.
"""

from __future__ import annotations

import re
from typing import Any

#: Largest diagram or campaign file read, in bytes.
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of arrays, inline tables and tables (``[[1, 2], [3, 4]]`` is 2).
MAX_NESTING = 32
#: Longest chain of ``${}`` references (``b = "${a}"``, ``c = "${b}"``: 2).
MAX_REFERENCE_DEPTH = 64
#: Largest value built by substituting references (characters and elements; a value with no
#: reference is the file's own, bounded by :data:`MAX_FILE_BYTES`).
MAX_EXPANDED_SIZE = 100_000
#: Everything substituted for ``${}`` references while building one diagram.
MAX_TOTAL_EXPANSION = 2_000_000
#: Deepest nesting of subsystems (files and ``[subsystems.<name>]`` definitions).
MAX_SUBSYSTEM_DEPTH = 32
#: Most distinct subsystem files read for one diagram.
MAX_SUBSYSTEM_FILES = 1000
#: Most block and subsystem instances built for one diagram (all levels together).
MAX_BLOCKS = 50_000

# Strings and comments (skipped) and the brackets that nest, in TOML text.
_TOKENS = re.compile(r'"""(?:[^\\]|\\.)*?"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\''
                     r'|#[^\n]*|[\[\]{}\n]', re.S)


def nesting_line(text: str, limit: int = MAX_NESTING) -> int | None:
    """The 1-based line where brackets in ``text`` first nest deeper than ``limit``, if any.

    A linear scan that skips strings and comments; run before the TOML parser, which
    recurses once per level and would exhaust Python's stack on a file nested 500 deep.
    """
    if text.count("[") + text.count("{") <= limit:
        return None
    depth = 0
    line = 1
    for m in _TOKENS.finditer(text):
        tok = m.group(0)
        if tok == "\n":
            line += 1
        elif tok in "[{":
            depth += 1
            if depth > limit:
                return line
        elif tok in "]}":
            depth = max(depth - 1, 0)
        elif tok[0] in "\"'":
            line += tok.count("\n")
    return None


def too_deep(doc: Any, limit: int = MAX_NESTING) -> tuple[str, ...] | None:
    """The key path (table names) to a value nested deeper than ``limit`` in ``doc``, if any.

    Dotted keys and table headers (``[a.b.c.d]``) nest without brackets; this catches them
    after parsing, without recursion.
    """
    stack: list[tuple[Any, int, tuple[str, ...]]] = [(doc, 0, ())]
    while stack:
        v, depth, path = stack.pop()
        if isinstance(v, dict):
            children = [(x, (*path, str(k)) if len(path) < 8 else path) for k, x in v.items()]
        elif isinstance(v, list):
            children = [(x, path) for x in v]
        else:
            continue
        if depth >= limit:
            return path
        stack.extend((x, depth + 1, p) for x, p in children
                     if isinstance(x, (dict, list)))
    return None


#: TOML's integers are 64-bit: "if an integer cannot be represented losslessly, an error must be
#: thrown" (TOML 1.0.0, Integer). Python's tomllib reads any length, so this is checked after.
INT64_MIN, INT64_MAX = -(2 ** 63), 2 ** 63 - 1


def integer_beyond_64_bits(doc: Any) -> tuple[tuple[str, ...], int] | None:
    """The key path (table names) to the first integer of ``doc`` outside TOML's 64-bit
    range, and that integer; ``None`` if there is none. Iterative, like :func:`too_deep`."""
    stack: list[tuple[Any, tuple[str, ...]]] = [(doc, ())]
    while stack:
        v, path = stack.pop()
        if isinstance(v, dict):
            stack.extend((x, (*path, str(k)) if len(path) < 8 else path)
                         for k, x in reversed(v.items()))
        elif isinstance(v, list):
            stack.extend((x, path) for x in reversed(v))
        elif isinstance(v, int) and not isinstance(v, bool) and not INT64_MIN <= v <= INT64_MAX:
            return path, v
    return None


def measure(v: Any, cap: int = MAX_EXPANDED_SIZE) -> tuple[int, int]:
    """``(size, depth)`` of ``v``: characters and elements (strings count their length,
    containers one plus their elements) and nesting depth; counting stops soon after
    ``cap``."""
    total = 0
    deepest = 0
    stack: list[tuple[Any, int]] = [(v, 0)]
    while stack and total <= cap:
        x, depth = stack.pop()
        if isinstance(x, str):
            total += max(len(x), 1)
        elif isinstance(x, (dict, list)):
            total += 1
            deepest = max(deepest, depth + 1)
            stack.extend((y, depth + 1) for y in (x.values() if isinstance(x, dict) else x))
        else:
            n = getattr(x, "size", 1)  # an array given through the Python API
            total += n if isinstance(n, int) and n > 0 else 1
    return total, deepest


class ExpansionBudget:
    """What ``${}`` substitution may still produce while building one diagram."""

    def __init__(self, total: int | None = None):
        self.total = MAX_TOTAL_EXPANSION if total is None else total
        self.left = self.total

    def spend(self, n: int) -> bool:
        """Take ``n`` from the budget; ``False`` once it is exhausted."""
        self.left -= n
        return self.left >= 0
