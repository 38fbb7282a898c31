"""Data files of blocks (tables, time series): where a name points, and how the file is read.

A block parameter such as ``file = "aero.csv"`` names a CSV or ``.npz`` file. From a diagram
file the name is resolved relative to the file that says it, and must stay inside the top
diagram's folder tree (or an ``--allow-path`` folder): the diagram loader installs that rule
for the duration of a block's construction with :func:`resolving_with` (see
:mod:`blocksim.files.datafiles`). From Python, with no rule installed, a relative name is taken
from the current folder.

Formats:

* a *1-D table* or a *time series*: CSV with one row per sample, the first column the
  breakpoint (or time), the others the values; a first row that is not all numbers is a header
  and is skipped. ``.npz``: arrays ``breakpoints`` (or ``t``) and ``values`` (or ``y``).
* a *2-D table*: CSV whose first row holds the breakpoints of the second input (its first cell
  is ignored) and whose first column holds those of the first input; the body holds the
  values. ``.npz``: arrays ``breakpoints1``, ``breakpoints2`` and ``values``.
* an *n-D table*: ``.npz`` with ``breakpoints1`` ... ``breakpointsN`` and ``values`` of shape
  ``(n1, ..., nN)``.

Every problem is a :class:`~blocksim.errors.DiagramError` naming the file (and, for CSV, the
line); the diagram loader adds the diagram file and the block's line.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import stat
import zipfile
from collections.abc import Callable, Iterator
from contextvars import ContextVar
from pathlib import Path

import numpy as np

from blocksim.errors import DiagramError

#: A data file is read only up to this size (bytes).
MAX_DATA_BYTES = 64 * 1024 * 1024

#: ``resolver(ref) -> Path``: the rule of the diagram file being built, or ``None``.
_RESOLVER: ContextVar[Callable[[str], Path] | None] = ContextVar("blocksim_data_resolver",
                                                                 default=None)


@contextlib.contextmanager
def resolving_with(resolver: Callable[[str], Path]) -> Iterator[None]:
    """Resolve data-file names with ``resolver`` (raising DiagramError) inside the block."""
    token = _RESOLVER.set(resolver)
    try:
        yield
    finally:
        _RESOLVER.reset(token)


def data_path(ref: str) -> Path:
    """The path of data file ``ref``: by the installed rule, else relative to the current
    folder. The file must exist and be a regular file."""
    if not isinstance(ref, str) or not ref.strip():
        raise DiagramError("file must be a path string (a .csv or .npz file)")
    if "\0" in ref:
        raise DiagramError("file: the path contains a NUL byte")
    resolver = _RESOLVER.get()
    p = resolver(ref) if resolver is not None else Path(ref)
    try:
        regular = stat.S_ISREG(os.stat(p).st_mode)
    except OSError:
        raise DiagramError(f"data file {ref!r} not found (looked for {p})") from None
    if not regular:
        raise DiagramError(f"data file {ref!r} is not a regular file")
    if p.suffix.lower() not in (".csv", ".npz"):
        raise DiagramError(f"data file {ref!r}: the name must end in .csv or .npz")
    return p


def _read_bytes(p: Path, ref: str) -> bytes:
    try:
        with open(p, "rb") as fh:
            raw = fh.read(MAX_DATA_BYTES + 1)
    except OSError as e:
        raise DiagramError(f"data file {ref!r} cannot be read: {e.strerror or e}") from None
    if len(raw) > MAX_DATA_BYTES:
        raise DiagramError(f"data file {ref!r} is larger than the limit of {MAX_DATA_BYTES} "
                           "bytes")
    return raw


def _number(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def read_csv_rows(ref: str) -> list[tuple[int, list[float]]]:
    """The numeric rows of CSV file ``ref`` with their line numbers (a header row, blank
    lines and ``#`` comments skipped); a non-number in the body names its line."""
    p = data_path(ref)
    try:
        text = _read_bytes(p, ref).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DiagramError(f"data file {ref!r} is not UTF-8 text") from None
    rows: list[tuple[int, list[float]]] = []
    first = True
    for ln, cells in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in cells]
        if not any(cells) or cells[0].startswith("#"):
            continue
        nums = [_number(c) for c in cells]
        header, first = first, False
        if any(v is None for v in nums):
            if header and all(v is None for v in nums):
                continue  # a header: the first line, no numbers
            bad = next(c for c, v in zip(cells, nums, strict=True) if v is None)
            raise DiagramError(f"{ref}, line {ln}: {bad!r} is not a number")
        if rows and len(nums) != len(rows[0][1]):
            raise DiagramError(f"{ref}, line {ln}: {len(nums)} columns, the first data row "
                               f"(line {rows[0][0]}) has {len(rows[0][1])}")
        rows.append((ln, nums))  # type: ignore[arg-type]
    if not rows:
        raise DiagramError(f"data file {ref!r} holds no numbers")
    return rows


def read_npz(ref: str) -> dict[str, np.ndarray]:
    """The arrays of ``.npz`` file ``ref`` (no pickled objects)."""
    p = data_path(ref)
    raw = _read_bytes(p, ref)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            size = sum(info.file_size for info in zf.infolist())
        if size > MAX_DATA_BYTES:
            raise DiagramError(f"data file {ref!r} unpacks to {size} bytes, more than the "
                               f"limit of {MAX_DATA_BYTES}")
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            return {k: np.asarray(z[k], dtype=float) for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, TypeError) as e:
        raise DiagramError(f"data file {ref!r} is not a readable .npz file of numbers: "
                           f"{e}") from None


def _pick(arrays: dict[str, np.ndarray], ref: str, *names: str) -> np.ndarray:
    for n in names:
        if n in arrays:
            return arrays[n]
    raise DiagramError(f"data file {ref!r} has no array {' or '.join(map(repr, names))} "
                       f"(it has: {', '.join(arrays) or 'none'})")


def read_columns(ref: str) -> tuple[np.ndarray, np.ndarray]:
    """A 1-D table or time series: (first column, the other columns as ``(n, m)``)."""
    if ref.lower().endswith(".npz"):
        a = read_npz(ref)
        x = _pick(a, ref, "breakpoints", "breakpoints1", "t")
        y = _pick(a, ref, "values", "y")
        y = y.reshape(len(x), -1) if y.size % max(len(x), 1) == 0 else y
        return x.reshape(-1), y
    rows = read_csv_rows(ref)
    data = np.array([r for _, r in rows], dtype=float)
    if data.shape[1] < 2:
        raise DiagramError(f"data file {ref!r}: needs at least two columns (breakpoint or "
                           "time, then values)")
    return data[:, 0], data[:, 1:]


def read_grid(ref: str, ndim: int) -> tuple[list[np.ndarray], np.ndarray]:
    """An ``ndim``-D table: (breakpoints of each input, values of shape ``(n1, ..., nN)``)."""
    if ref.lower().endswith(".npz"):
        a = read_npz(ref)
        if ndim == 1:
            x, y = read_columns(ref)
            return [x], y.reshape(-1)
        bps = [_pick(a, ref, f"breakpoints{d + 1}").reshape(-1) for d in range(ndim)]
        return bps, _pick(a, ref, "values")
    if ndim == 1:
        x, y = read_columns(ref)
        if y.shape[1] != 1:
            raise DiagramError(f"data file {ref!r}: a 1-D table has two columns (breakpoint, "
                               f"value), this one has {y.shape[1] + 1}")
        return [x], y[:, 0]
    if ndim != 2:
        raise DiagramError(f"data file {ref!r}: a {ndim}-D table is read from a .npz file "
                           "(CSV holds 1-D and 2-D tables)")
    p = data_path(ref)
    try:
        text = _read_bytes(p, ref).decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DiagramError(f"data file {ref!r} is not UTF-8 text") from None
    lines = [(ln, [c.strip() for c in cells])
             for ln, cells in enumerate(csv.reader(io.StringIO(text)), start=1)
             if any(c.strip() for c in cells) and not cells[0].strip().startswith("#")]
    if len(lines) < 2:
        raise DiagramError(f"data file {ref!r}: a 2-D table needs a row of breakpoints and "
                           "at least one row of values")
    out = []
    for k, (ln, cells) in enumerate(lines):
        vals = cells[1:] if k == 0 else cells
        nums = [_number(c) for c in vals]
        if any(v is None for v in nums):
            bad = next(c for c, v in zip(vals, nums, strict=True) if v is None)
            raise DiagramError(f"{ref}, line {ln}: {bad!r} is not a number")
        if k and len(nums) != len(out[0]) + 1:
            raise DiagramError(f"{ref}, line {ln}: {len(nums)} cells, expected "
                               f"{len(out[0]) + 1} (a breakpoint, then one value per column)")
        out.append(nums)
    head = np.array(out[0], dtype=float)
    body = np.array(out[1:], dtype=float)
    return [body[:, 0], head], body[:, 1:]
