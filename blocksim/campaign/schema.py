"""What a campaign file may contain: its tables and keys, and the checks of each set.

The structural checks need no diagram: :func:`check_set` and :func:`check_entry` read the
``[sets.<name>]`` tables into :class:`SetTable` and :class:`VaryEntry`; the varied names are
resolved against the built model later (:mod:`blocksim.campaign.cases`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from blocksim.errors import suggest
from blocksim.files.document import FileContext
from blocksim.files.errors import DiagramFileError
from blocksim.files.kinds import describe_value
from blocksim.files.schema import is_finite_number as is_finite_number  # re-exported
from blocksim.run.settings import FILE_KEYS, RunSettings, SettingError

#: Version of the campaign file format (``[campaign] format = 1``).
FORMAT_VERSION = 1
#: Cases per chunk when neither the file nor ``--chunk-size`` says.
DEFAULT_CHUNK_SIZE = 8
#: More cases than this are refused (a typo in a grid, most likely).
MAX_CASES = 10_000_000

#: Top-level tables of a campaign file.
TOP_KEYS = ("campaign", "solver", "labels", "sets", "metrics", "traces", "criteria", "report")
#: Keys of ``[campaign]``.
CAMPAIGN_KEYS = ("name", "description", "format", "diagram", "param_set", "overrides", "seed",
                 "chunk_size", "t_end")
#: Keys of a campaign's ``[solver]``: the run settings of a diagram file's ``[solver]``
#: (:data:`~blocksim.run.settings.FILE_KEYS`) but the horizon and breakpoints, which the
#: campaign's own ``[campaign]`` table and the diagram set.
SOLVER_KEYS = tuple(k for k in FILE_KEYS if k not in ("t_start", "t_end", "breakpoints"))
_SET_KEYS = ("description", "count", "design", "vary")
_COMBINATIONS = ("product", "oat")
GRID = ("grid", "linspace", "sign")
RANDOM = ("uniform", "normal", "choice")
_DISTS = ("value", *GRID, *RANDOM)
_APPLY = ("value", "offset", "relative")
TRACE_KEYS = ("signal", "minus", "window", "reduce")
CRITERION_KEYS = ("metric", "op", "value")
REPORT_KEYS = ("worst", "n_worst", "sensitivity")
OPS = ("<", "<=", ">", ">=", "==", "!=")
IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
TARGET = re.compile(r"^(?:(x0):)?([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)"
                     r"(?:\[\s*(\*|-?\d+(?:\s*,\s*-?\d+)*)\s*\])?$")



def is_number(v: Any) -> bool:
    """An int or float that is not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_horizon(ctx: FileContext, settings: RunSettings, t_end: float,
                  solver_table: dict[str, Any]) -> RunSettings:
    """The diagram's ``settings`` (the campaign's ``[solver]`` applied) over the campaign's
    horizon ``t_end``, checked as every case will run them (:meth:`RunSettings.check`: the
    steps and samples against their limits). An error points at the campaign's ``[solver]``
    key it names, else at ``[campaign] t_end``."""
    try:
        return settings.replace(t_end=float(t_end)).check()
    except SettingError as e:
        key = "method" if e.setting == "solver" else e.setting
        if key in solver_table:
            raise ctx.error(str(e), ("solver",), key) from None
        raise ctx.error(f"{e} (with the diagram's [solver] settings)", ("campaign",),
                        "t_end") from None


def describe(v: Any) -> str:
    """A value in messages (``the integer 3``, ``a table``)."""
    return describe_value(v)



@dataclass
class VaryEntry:
    """One ``[sets.<s>.vary]`` entry as written: target text, distribution and its arguments."""

    target: str
    dist: str
    args: Any
    apply: str
    path: tuple[str, ...]

    @property
    def is_grid(self) -> bool:
        return self.dist in GRID

    @property
    def is_random(self) -> bool:
        return self.dist in RANDOM


@dataclass
class SetTable:
    """One ``[sets.<name>]`` table."""

    name: str
    description: str
    count: int
    design: str
    entries: list[VaryEntry]



def check_named(ctx: FileContext, table: dict[str, Any], what: str, required: tuple[str, ...]
                ) -> dict[str, dict[str, Any]]:
    """A ``[metrics]`` or ``[traces]`` table: identifier names, tables with ``required`` strings."""
    for n, t in table.items():
        if not IDENT.fullmatch(n):
            raise ctx.error(f"{what} name {n!r} must be an identifier (letters, digits, _)",
                             (what,), n)
        if not isinstance(t, dict):
            raise ctx.error(f"{what} entry {n!r} must be a table, e.g. {n} = {{ "
                             f"{required[0]} = \"...\" }}", (what,), n)
        for k in required:
            if not isinstance(t.get(k), str):
                raise ctx.error(f"{what} entry {n!r} needs {k} = \"...\" (a string)",
                                 (what,), n)
    return {n: dict(t) for n, t in table.items()}

def check_set(ctx: FileContext, name: str, t: Any, seed: int | None) -> SetTable:
    """One ``[sets.<name>]`` table (``seed``: the campaign's, needed by random draws)."""
    path = ("sets", name)
    if not isinstance(t, dict):
        raise ctx.error(f"set {name!r} must be a table", path)
    if not IDENT.fullmatch(name):
        raise ctx.error(f"set name {name!r} must be an identifier", path)
    for k in t:
        if k not in _SET_KEYS:
            raise ctx.error(f"unknown key {k!r}" + suggest(k, _SET_KEYS)
                             + f"; a set has: {', '.join(_SET_KEYS)}", path, k)
    count = t.get("count", 1)
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise ctx.error(f"count must be a positive integer, got {describe(count)}", path,
                         "count")
    design = t.get("design", "product")
    if design not in _COMBINATIONS:
        raise ctx.error(f"design must be one of {', '.join(_COMBINATIONS)}, got "
                         f"{describe(design)}", path, "design")
    desc = t.get("description", "")
    if not isinstance(desc, str):
        raise ctx.error("description must be a string", path, "description")
    vary = t.get("vary", {})
    if not isinstance(vary, dict):
        raise ctx.error("vary must be a table of NAME = { distribution }", path, "vary")
    vpath = (*path, "vary")
    entries = [check_entry(ctx, vpath, k, v) for k, v in vary.items()]
    random = [e for e in entries if e.is_random]
    if random and seed is None:
        raise ctx.error(f"set {name!r} draws {random[0].target!r} at random: give "
                         "[campaign] seed = <integer> so that the draws can be repeated",
                         vpath, random[0].target)
    if count > 1 and not random:
        raise ctx.error(f"count = {count} but set {name!r} draws nothing at random: "
                         "every repetition would be the same case", path, "count")
    if design == "oat":
        if random:
            raise ctx.error(f"design = \"oat\" varies one grid entry at a time; "
                             f"{random[0].target!r} is random", vpath, random[0].target)
        if not any(e.is_grid for e in entries):
            raise ctx.error("design = \"oat\" needs at least one grid, linspace or sign "
                             "entry", path, "design")
    return SetTable(name, desc, count, design, entries)

def check_entry(ctx: FileContext, path: tuple[str, ...], target: str, v: Any) -> VaryEntry:
    """One ``[sets.<s>.vary]`` entry: a name to vary and its distribution."""
    if not TARGET.fullmatch(target):
        raise ctx.error(f"{target!r} is not a name to vary: write a block parameter "
                         "\"blk.param\", an element \"blk.param[3]\", each element "
                         "\"blk.param[*]\", an initial state \"x0:blk[0]\" or a "
                         "[parameters] name", path, target)
    if not isinstance(v, dict):
        v = {"value": v}
    dists = [k for k in v if k in _DISTS]
    other = [k for k in v if k not in _DISTS and k != "apply"]
    if other:
        k = other[0]
        raise ctx.error(f"{target!r}: unknown key {k!r}" + suggest(k, (*_DISTS, "apply"))
                         + f"; give one of {', '.join(_DISTS)} (and optionally apply)",
                         path, target)
    if len(dists) != 1:
        raise ctx.error(f"{target!r}: give exactly one of {', '.join(_DISTS)}, got "
                         f"{', '.join(dists) or 'none'}", path, target)
    dist = dists[0]
    args = v[dist]
    apply = v.get("apply", "value")
    if apply not in _APPLY:
        raise ctx.error(f"{target!r}: apply must be one of {', '.join(_APPLY)}, got "
                         f"{describe(apply)}", path, target)

    def bad(what: str) -> DiagramFileError:
        return ctx.error(f"{target!r}: {dist} {what}, got {describe(args)}", path, target)

    def numeric(x: Any) -> bool:
        if is_number(x):
            return True
        return isinstance(x, list) and bool(x) and all(numeric(y) for y in x)

    if dist == "value":
        if not numeric(args):
            raise bad("must be a number or a list of numbers")
    elif dist in ("grid", "choice"):
        if not isinstance(args, list) or not args or not all(numeric(a) for a in args):
            raise bad("must be a non-empty list of values (numbers or lists of numbers)")
    elif dist == "linspace":
        if not (isinstance(args, list) and len(args) == 3 and all(map(is_number, args))
                and isinstance(args[2], int) and args[2] >= 1
                and all(map(is_finite_number, args[:2]))):
            raise bad("must be [lo, hi, n] (finite numbers, n a positive integer)")
        if args[2] > MAX_CASES:  # before the points are made: 1e9 of them would not fit
            raise ctx.error(f"{target!r}: linspace has n = {args[2]} points, more than the "
                            f"{MAX_CASES} cases a campaign may have (MAX_CASES)", path, target)
    elif dist == "sign":
        if not (is_number(args) and math.isfinite(args) and args > 0):
            raise bad("must be a positive number a (the corners -a and +a)")
    elif dist == "uniform":
        if not (isinstance(args, list) and len(args) == 2 and all(map(is_number, args))
                and all(math.isfinite(a) for a in args) and args[0] <= args[1]):
            raise bad("must be [lo, hi] (finite, lo <= hi)")
    elif dist == "normal" and not (
            isinstance(args, list) and len(args) == 2 and all(map(is_number, args))
            and all(math.isfinite(a) for a in args) and args[1] >= 0):
        raise bad("must be [mu, sigma] (finite, sigma >= 0)")
    return VaryEntry(target, dist, args, apply, path)
