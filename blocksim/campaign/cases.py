"""Campaign cases: varied names resolved against the built model, and every case generated.

Case generation is deterministic and independent of chunking: the random values of case ``j``
of set ``s`` for the varied name ``n`` come from their own PCG64 stream, seeded by
``SeedSequence(seed, spawn_key=(key(s), j, key(n)))`` (``key`` is :func:`stable_key`), and are
drawn as uniform doubles only (normal values through the inverse normal CDF), whose bit
patterns numpy guarantees for PCG64 on every platform.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from blocksim.campaign.execute import Case
from blocksim.campaign.schema import TARGET, SetTable, VaryEntry, describe
from blocksim.errors import DiagramError, suggest
from blocksim.files.document import FileContext
from blocksim.run.context import check_rate_param


def stable_key(text: str) -> int:
    """A 64-bit integer from ``text`` (for seeding: the same on every machine and run)."""
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:8], "little")


@dataclass
class Target:
    """A varied quantity resolved against the built model.

    ``kind`` is ``"param"`` (a block parameter, set through ``simulate(params=...)``),
    ``"state"`` (a block's initial state, ``simulate(x0=...)``) or ``"file"`` (a
    ``[parameters]`` value of the diagram file: the model is rebuilt for it). ``flat`` are the
    flat element positions the entry covers within the quantity's full value.
    """

    key: str
    kind: str
    name: str
    shape: tuple[int, ...]
    flat: np.ndarray

    @property
    def size(self) -> int:
        return int(self.flat.size)


@dataclass
class Entry:
    """A vary entry with its target resolved and its values in the target's element layout."""

    raw: VaryEntry
    target: Target
    values: list[np.ndarray] = field(default_factory=list)  # grid points / the fixed value

    @property
    def dist(self) -> str:
        return self.raw.dist


@dataclass(frozen=True)
class SetInfo:
    """Where a set's cases are in the campaign."""

    name: str
    description: str
    first: int
    count: int
    design: str



def resolve_targets(ctx: FileContext, raw: VaryEntry, model: Any,
                    file_values: Mapping[str, Any], nominal: dict[str, np.ndarray]
                    ) -> list[Target]:
    """The targets of entry ``raw`` in the built ``model`` (a block parameter, an initial state
    or a ``[parameters]`` value of the diagram); ``nominal`` collects their nominal values."""
    m = TARGET.fullmatch(raw.target)
    assert m is not None  # checked when read
    is_state, name, index = m.group(1) is not None, m.group(2), m.group(3)
    if is_state:
        if name not in model.state_slices:
            raise ctx.error(f"{raw.target!r}: no block with states named {name!r}"
                             + suggest(name, model.state_slices), raw.path, raw.target)
        kind, key = "state", f"x0:{name}"
        sl = model.state_slices[name]
        value = np.asarray(model.initial_state()[sl], dtype=float)
    elif name in model.param_slices:
        try:
            check_rate_param(raw.target, model.layout.rate_params, name)
        except DiagramError as e:
            raise ctx.error(str(e), raw.path, raw.target) from None
        kind, key = "param", name
        value = np.asarray(model.get_param(name), dtype=float)
    elif "." not in name and name in file_values:
        kind, key = "file", name
        try:
            value = np.asarray(file_values[name], dtype=float)
        except (TypeError, ValueError):
            raise ctx.error(f"{raw.target!r}: the diagram's parameter {name!r} is "
                             f"{describe(file_values[name])}; only numbers can be varied",
                             raw.path, raw.target) from None
    else:
        cands = [*model.param_slices, *file_values]
        hint = ""
        if "." in name and name.split(".", 1)[0] not in {k.split(".", 1)[0]
                                                         for k in model.param_slices}:
            hint = "; a subsystem's [parameters] value cannot be varied: vary the block " \
                   "parameter it sets"
        raise ctx.error(f"{raw.target!r}: not a block parameter of the built model or a "
                         "[parameters] name of the diagram" + suggest(name, cands) + hint,
                         raw.path, raw.target)
    nominal.setdefault(key, value)
    shape = tuple(value.shape)
    size = int(value.size)
    if index is None:
        return [Target(key, kind, name, shape, np.arange(size))]
    if index == "*":
        if not shape:
            raise ctx.error(f"{raw.target!r}: {name} is a scalar; [*] applies to vectors "
                             "and matrices", raw.path, raw.target)
        return [Target(key, kind, name, shape, np.array([e])) for e in range(size)]
    idx = tuple(int(i) for i in index.split(","))
    if len(idx) != len(shape):
        raise ctx.error(f"{raw.target!r}: {key} has shape {shape}, so it takes "
                         f"{len(shape)} index{'es' if len(shape) != 1 else ''}, got "
                         f"{len(idx)}", raw.path, raw.target)
    norm = []
    for i, n in zip(idx, shape, strict=True):
        if not -n <= i < n:
            raise ctx.error(f"{raw.target!r}: index {i} is out of range for {key} of "
                             f"shape {shape}", raw.path, raw.target)
        norm.append(i % n)
    flat = int(np.ravel_multi_index(tuple(norm), shape))
    return [Target(key, kind, name, shape, np.array([flat]))]


def entry_values(ctx: FileContext, raw: VaryEntry, tgt: Target) -> list[np.ndarray]:
    """Grid points (or the fixed value) of an entry, each of the target's element count."""
    if raw.dist == "value":
        items = [raw.args]
    elif raw.dist == "grid":
        items = list(raw.args)
    elif raw.dist == "linspace":
        lo, hi, n = raw.args
        items = [float(v) for v in np.linspace(lo, hi, n)]
    elif raw.dist == "sign":
        items = [-float(raw.args), float(raw.args)]
    elif raw.dist == "choice":
        items = list(raw.args)
    else:
        return []
    return [_fit(ctx, raw, tgt, it) for it in items]


def _fit(ctx: FileContext, raw: VaryEntry, tgt: Target, item: Any) -> np.ndarray:
    a = np.asarray(item, dtype=float).reshape(-1)
    if a.size == 1:
        return np.full(tgt.size, float(a[0]))
    if a.size != tgt.size:
        raise ctx.error(f"{raw.target!r}: a value of {a.size} elements for "
                         f"{tgt.size} element{'s' if tgt.size != 1 else ''} (give one "
                         "number, or one per element)", raw.path, raw.target)
    return a


def element_labels(ctx: FileContext, labels: Mapping[str, Any], key: str, tgt: Target
                   ) -> list[str] | None:
    """The ``[labels]`` of ``key``, one per element of the target, or ``None``."""
    lab = labels.get(key)
    if lab is None:
        return None
    n = int(np.prod(tgt.shape)) if tgt.shape else 1
    lab = [lab] if isinstance(lab, str) else list(lab)
    if len(lab) != n:
        raise ctx.error(f"labels of {key!r}: {len(lab)} given, {key} has {n} elements",
                         ("labels",), key)
    return lab


def make_case(seed: int | None, index: int, j: int, st: SetTable, entries: list[Entry],
              targets: Mapping[str, Target], nominal: Mapping[str, np.ndarray],
              col_of: Mapping[tuple[str, int], int], nominal_row: np.ndarray) -> Case:
    """Case ``j`` of set ``st`` (number ``index`` in the campaign): its values and its row."""
    assign: list[tuple[Entry, np.ndarray]] = []
    grid = [e for e in entries if e.raw.is_grid]
    if st.design == "oat":
        k = j
        for e in grid:
            if k < len(e.values):
                assign.append((e, e.values[k]))
                break
            k -= len(e.values)
    else:
        g, _ = divmod(j, st.count)
        if grid:
            pos = np.unravel_index(g, tuple(len(e.values) for e in grid))
            assign += [(e, e.values[int(p)]) for e, p in zip(grid, pos, strict=True)]
        for e in entries:
            if e.raw.is_random:
                assign.append((e, draw(seed, e, st, j)))
    assign += [(e, e.values[0]) for e in entries if e.dist == "value"]
    full: dict[str, np.ndarray] = {}
    row = nominal_row.copy()
    for e, v in assign:
        key = e.target.key
        base = nominal[key].reshape(-1)
        cur = full.setdefault(key, base.copy())
        nom = base[e.target.flat]
        if e.raw.apply == "offset":
            v = nom + v
        elif e.raw.apply == "relative":
            v = nom * (1.0 + v)
        cur[e.target.flat] = v
        for el, val in zip(e.target.flat.tolist(), v.tolist(), strict=True):
            row[col_of[(key, el)]] = val
    params, x0, overrides = {}, {}, {}
    for key, flat in full.items():
        tgt = targets[key]
        value = flat.reshape(tgt.shape)
        if tgt.kind == "param":
            params[tgt.name] = value
        elif tgt.kind == "state":
            x0[tgt.name] = value
        else:
            overrides[tgt.name] = value.tolist() if tgt.shape else float(value)
    return Case(index, st.name, params, x0, overrides, row)


def draw(seed: int | None, e: Entry, st: SetTable, j: int) -> np.ndarray:
    """The random values of entry ``e`` in case ``j`` of set ``st`` (see the module docstring)."""
    ss = np.random.SeedSequence(seed, spawn_key=(stable_key(st.name), j,
                                                      stable_key(e.raw.target)))
    u = np.random.Generator(np.random.PCG64(ss)).random(e.target.size)
    a = e.raw.args
    if e.dist == "uniform":
        return a[0] + (a[1] - a[0]) * u
    if e.dist == "normal":
        from scipy.special import ndtri

        # u = k / 2**53 may be 0: centre it in its interval so that ndtri stays finite.
        return a[0] + a[1] * ndtri(u + 2.0 ** -54)
    # choice: e.values holds the choices, each already one value per element.
    pick = np.minimum((u * len(e.values)).astype(np.int64), len(e.values) - 1)
    return np.array([e.values[p][i] for i, p in enumerate(pick.tolist())])


def set_size(st: SetTable, entries: Sequence[Entry]) -> int:
    """How many cases set ``st`` makes."""
    grid = [len(e.values) for e in entries if e.raw.is_grid]
    if st.design == "oat":
        return sum(grid)
    return int(np.prod(grid, dtype=np.int64)) * st.count if grid else st.count


def element_name(key: str, shape: tuple[int, ...], flat: int) -> str:
    """``key[i,j]``: the column name of element ``flat`` of a quantity of ``shape``."""
    if not shape:
        return key
    idx = np.unravel_index(flat, shape)
    return f"{key}[{','.join(str(int(i)) for i in idx)}]"
