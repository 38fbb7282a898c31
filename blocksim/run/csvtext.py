"""``%.10g`` text of a float table, compiled: the same bytes as Python's ``%`` formatting.

:func:`format_rows` turns a 2-D float array into CSV lines (values joined by ``,``, each line
ended by ``\\n``) exactly as ``",".join(["%.10g"] * ncols) % row`` writes every row, at about
a twentieth of the cost. Each value's ten significant digits are found from a double-double
product ``|v| * 10^k`` (error below 1e-20 of a unit in the last digit), rounded to nearest;
the values this cannot decide for certain are left to Python's own formatting:

- non-finite values;
- values within 1e-9 of a unit in the tenth digit of a rounding tie (no double comes close
  to that in practice: a tie needs an exact eleven-digit decimal).

Their rows are formatted by Python and spliced in, so the text is always identical.
Without numba, :func:`format_rows` returns ``None`` and the caller formats in Python.
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np

#: Tables with fewer values are formatted by Python (:func:`blocksim.run.results.write_csv`):
#: importing numba and loading the formatter cost more than Python's formatting saves there.
COMPILED_MIN = 200_000
def available() -> bool:
    """Whether the compiled formatter can run (numba is installed)."""
    return importlib.util.find_spec("numba") is not None


def kernel() -> Any:
    """The compiled formatter and its tables ``(rows_text, hi, lo)``, or ``None`` without
    numba."""
    if not available():
        return None
    from blocksim.run import csvkernel

    return (csvkernel.rows_text, *csvkernel.pow10_table())


def format_rows(data: np.ndarray) -> bytes | None:
    """The CSV lines of ``data`` (2-D float64): ``%.10g`` values joined by ``,``, a ``\\n``
    after each row, byte for byte as Python's ``%`` writes them; ``None`` without numba."""
    k = kernel()
    if k is None:
        return None
    rows_text, hi, lo = k
    data = np.ascontiguousarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] == 0:
        raise ValueError("format_rows: a 2-D array with at least one column")
    out, n, skipped, at, nskip = rows_text(data, hi, lo)
    if not nskip:
        return out[:n].tobytes()
    fmt = ",".join(["%.10g"] * data.shape[1]) + "\n"
    parts: list[bytes] = []
    prev = 0
    for row, pos in zip(skipped[:nskip].tolist(), at[:nskip].tolist(), strict=True):
        parts.append(out[prev:pos].tobytes())
        parts.append((fmt % tuple(data[row].tolist())).encode("ascii"))
        prev = pos
    parts.append(out[prev:n].tobytes())
    return b"".join(parts)
