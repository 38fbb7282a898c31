"""Result files: the formats :class:`~blocksim.run.results.SimulationResult` writes and reads.

A result is its time grid ``t``, the logged columns ``Y``, the states ``X`` and a *layout*
(signal names -> columns of ``Y``, shapes and units; states; state names; metadata), plain
JSON data. Each format stores those pieces; this module knows nothing else about results:

========  ==========================================================  =======================
suffix    what is written                                             read back
========  ==========================================================  =======================
``.npz``  ``t``, ``Y``, ``X`` and the layout as JSON text (numpy)     exactly
``.mat``  the same, through :func:`scipy.io.savemat` (MAT 5), plus     exactly
          a struct ``signals`` (one field per signal, named with
          ``_`` for what MATLAB names cannot hold) and the cell
          array ``signal_names`` of the real names
``.h5``   the same as datasets ``t``, ``Y``, ``X`` and an attribute   exactly
``.hdf5`` ``layout`` (h5py, the optional extra ``hdf5``); chunked, so
          a part of a long run is read without loading all of it
``.csv``  ``t`` and one column per signal element, ``%.10g``          to ``%.10g``; no states
========  ==========================================================  =======================
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.errors import BlocksimError

#: Suffix -> the format's name, for :meth:`SimulationResult.save` and ``load``.
SUPPORTED: dict[str, str] = {".npz": "numpy", ".mat": "MAT 5 (scipy.io)", ".h5": "HDF5",
                             ".hdf5": "HDF5", ".csv": "CSV"}

#: Layout of a result as the formats store it: ``signals`` (name -> [columns, shape, unit]),
#: ``states`` (block -> [start, stop]), ``state_names``, ``meta``.
Layout = dict[str, Any]

# A column name of a CSV: "name", "name[j]", either with " [unit]" after it.
_UNIT = re.compile(r"^(?P<name>.*?) \[(?P<unit>[^\[\]]*)\]$")
_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<j>\d+)\]$")


class ResultFormatError(BlocksimError, ValueError):
    """A result file of an unknown kind, or one that cannot be read (the message names it)."""


def suffix_of(path: str | os.PathLike, action: str) -> str:
    """The format suffix of ``path`` (``.npz`` when it has none), or a
    :class:`ResultFormatError` naming the supported ones."""
    suffix = Path(path).suffix.lower()
    if suffix == "" and action == "save":
        return ".npz"
    if suffix not in SUPPORTED:
        what = f"a {suffix!r} file" if suffix else "a file without a suffix"
        raise ResultFormatError(f"{path}: cannot {action} a result as {what}: the supported "
                                f"extensions are {', '.join(SUPPORTED)}")
    return suffix


class atomic_path:  # noqa: N801  (used like a function: `with atomic_path(p) as tmp`)
    """Context manager giving a temporary path next to ``path``; renamed into place on success.

    A run that fails or is interrupted leaves no half-written file where a good one was.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __enter__(self) -> str:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp",
                                        dir=self.path.parent)
        os.close(fd)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            os.replace(self.tmp, self.path)
        elif os.path.exists(self.tmp):
            os.unlink(self.tmp)


def _shapes(t: np.ndarray, Y: np.ndarray, X: np.ndarray) -> dict[str, list[int]]:
    return {"t": list(t.shape), "Y": list(Y.shape), "X": list(X.shape)}


def _unpack(path: Path, arrays: Mapping[str, Any], layout: Layout
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Layout]:
    """``t, Y, X`` in their stored shapes (a MAT file keeps 2-D shapes only)."""
    shapes = layout.get("shapes", {})
    out = []
    for key in ("t", "Y", "X"):
        if key not in arrays:
            raise ResultFormatError(f"{path}: not a blocksim result (no {key!r} in it)")
        a = np.asarray(arrays[key], dtype=float)
        out.append(a.reshape(shapes[key]) if key in shapes else a)
    return out[0].reshape(-1), out[1], out[2], layout


# -- MAT 5 ----------------------------------------------------------------------------------------
def matlab_names(names: list[str]) -> list[str]:
    """MATLAB field names for ``names``: letters, digits and ``_``, a letter first, at most 63
    characters, distinct (``plant.x[0]`` -> ``plant_x_0_``)."""
    out: list[str] = []
    seen: set[str] = set()
    for name in names:
        base = re.sub(r"[^0-9A-Za-z_]", "_", name)
        if not base[:1].isalpha():
            base = "s_" + base
        base = base[:60]
        field, k = base, 2
        while field in seen:
            field, k = f"{base[:57]}_{k}", k + 1
        seen.add(field)
        out.append(field)
    return out


def write_mat(path: Path, t: np.ndarray, Y: np.ndarray, X: np.ndarray, layout: Layout,
              signals: Mapping[str, np.ndarray]) -> None:
    """Write a MAT 5 file through :func:`scipy.io.savemat` (atomically)."""
    from scipy.io import savemat

    names = list(signals)
    fields = matlab_names(names)
    struct = {f: np.asarray(signals[n], dtype=float) for f, n in zip(fields, names, strict=True)}
    text = json.dumps({**layout, "shapes": _shapes(t, Y, X)})
    data = {"t": t.reshape(-1, 1), "Y": Y, "X": X, "layout": text,
            "signal_names": np.array(names, dtype=object).reshape(-1, 1)}
    if struct:
        data["signals"] = struct
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            savemat(fh, data, format="5", oned_as="column")
    except (OverflowError, ValueError) as e:  # MAT 5 holds no variable of 2 GB or more
        raise ResultFormatError(f"{path}: cannot be written as a MAT 5 file ({e}); save the "
                                "result as .h5 or .npz instead") from None


def read_mat(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, Layout]:
    """``t, Y, X, layout`` of a MAT file written by :func:`write_mat`."""
    from scipy.io import loadmat

    try:
        z = loadmat(path, variable_names=["t", "Y", "X", "layout"])
        layout = json.loads(str(np.asarray(z["layout"]).reshape(-1)[0]))
    except (KeyError, IndexError, json.JSONDecodeError):
        raise ResultFormatError(f"{path}: not a blocksim result (no layout in it)") from None
    except Exception as e:  # noqa: BLE001 - scipy's readers raise many kinds on bad bytes
        raise ResultFormatError(f"{path}: cannot be read as a MAT file: "
                                f"{type(e).__name__}: {e}") from None
    return _unpack(path, z, layout)


# -- HDF5 -----------------------------------------------------------------------------------------
def _h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise ImportError("HDF5 result files need h5py: pip install 'blocksim[hdf5]'") from None
    return h5py


def write_hdf5(path: Path, t: np.ndarray, Y: np.ndarray, X: np.ndarray, layout: Layout,
               compress: bool = False) -> None:
    """Write an HDF5 file through h5py (atomically); ``compress``: gzip the datasets."""
    h5py = _h5py()
    opts: dict[str, Any] = {"compression": "gzip"} if compress else {}
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for key, a in (("t", t), ("Y", Y), ("X", X)):
            chunked = a.size > 0 and a.ndim >= 1 and a.shape[0] > 0
            f.create_dataset(key, data=a, chunks=True if chunked else None,
                             **(opts if chunked else {}))
        f.attrs["layout"] = json.dumps({**layout, "shapes": _shapes(t, Y, X)})
        f.attrs["format"] = "blocksim result"


def read_hdf5(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, Layout]:
    """``t, Y, X, layout`` of an HDF5 file written by :func:`write_hdf5`."""
    h5py = _h5py()
    try:
        with h5py.File(path, "r") as f:
            if "layout" not in f.attrs:
                raise ResultFormatError(f"{path}: not a blocksim result (no layout in it)")
            layout = json.loads(f.attrs["layout"])
            arrays = {k: f[k][()] for k in ("t", "Y", "X") if k in f}
    except ResultFormatError:
        raise
    except Exception as e:  # noqa: BLE001 - h5py raises many kinds on bad files
        raise ResultFormatError(f"{path}: cannot be read as an HDF5 result: "
                                f"{type(e).__name__}: {e}") from None
    return _unpack(path, arrays, layout)


# -- CSV ------------------------------------------------------------------------------------------
def csv_header(names: list[str], units: Mapping[str, str | None] | None) -> list[str]:
    """Column headers: ``name``, with `` [unit]`` after it where ``units`` gives one."""
    units = units or {}
    return [f"{n} [{units[n]}]" if units.get(n) else n for n in names]


def read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, Layout]:
    """``t, Y, layout`` of a CSV written by ``SimulationResult.to_csv``.

    The first column is ``t``; columns ``name[0]``, ``name[1]``, ... in a row form the vector
    signal ``name`` (a matrix comes back flat), any other column a scalar signal; a header
    ``name [unit]`` gives the unit. The values are those of the text (``%.10g``).
    """
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().rstrip("\r\n")
    except (OSError, UnicodeDecodeError) as e:
        raise ResultFormatError(f"{path}: cannot be read: {e}") from None
    cols = header.split(",") if header else []
    if not cols or cols[0] not in ("t", "t [s]"):
        raise ResultFormatError(f"{path}: line 1: a result CSV starts with the column 't', "
                                f"got {header[:60]!r}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float,
                              encoding="utf-8")
    except ValueError as e:
        raise ResultFormatError(f"{path}: {e}") from None
    if data.size == 0:
        data = np.zeros((0, len(cols)))
    if data.shape[1] != len(cols):
        raise ResultFormatError(f"{path}: line 2: {data.shape[1]} values a row, but the header "
                                f"names {len(cols)} columns")
    signals: dict[str, list[Any]] = {}
    k = 1
    while k < len(cols):
        m = _UNIT.match(cols[k])
        name, unit = (m["name"], m["unit"]) if m else (cols[k], None)
        e = _ELEMENT.match(name)
        n = 1
        if e and int(e["j"]) == 0 and e["base"] not in signals:
            base = e["base"]
            while k + n < len(cols):
                nxt = _UNIT.match(cols[k + n])
                nxt_name = nxt["name"] if nxt else cols[k + n]
                if nxt_name != f"{base}[{n}]":
                    break
                n += 1
            signals[base] = [list(range(k - 1, k - 1 + n)), [n], unit]
        else:
            signals[name] = [[k - 1], [], unit]
        k += n
    layout = {"signals": signals, "states": {}, "state_names": [],
              "meta": {"file": str(path), "format": "csv"}}
    return data[:, 0].copy(), data[:, 1:], layout
