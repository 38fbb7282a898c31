"""Simulation results: time, logged signals, states, metadata; save, load, CSV, plot.

The file formats (npz, MAT, HDF5, CSV) are in :mod:`blocksim.run.result_files`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.run import result_files as rf
from blocksim.run.result_files import SUPPORTED, ResultFormatError, atomic_path

__all__ = ["COMPRESS_BELOW", "CSV_CHUNK_ROWS", "SUPPORTED", "ResultFormatError",
           "SimulationResult", "atomic_path", "jsonable", "write_csv"]

#: Results with fewer bytes of samples than this are saved compressed by default (where it
#: costs at most about 0.1 s); larger ones are stored uncompressed (see
#: :meth:`SimulationResult.save`).
COMPRESS_BELOW = 4 << 20

#: Rows formatted per write by :func:`write_csv`: large enough that the per-call overhead
#: vanishes, small enough that the formatted text (about 1 kB a row) stays a few MB.
CSV_CHUNK_ROWS = 2000


class SimulationResult:
    """Logged samples of a run.

    ``result.t`` is the time grid; ``result["plant.x"]`` an array of shape ``(len(t), *shape)``;
    ``result["plant.x[4]"]`` one element; ``result.state("plant")`` the block's states.
    ``result.meta`` holds the diagram name, solver, wall time, number of right-hand-side
    evaluations and, for a failed run, the failure.
    """

    def __init__(
        self,
        t: np.ndarray,
        Y: np.ndarray,
        X: np.ndarray,
        signals: Mapping[str, tuple[np.ndarray, tuple[int, ...], str | None]],
        states: Mapping[str, tuple[int, int]],
        state_names: list[str],
        meta: dict[str, Any] | None = None,
        events: Iterable[tuple[float, str, str]] | None = None,
    ):
        self.t = np.asarray(t, dtype=float)
        self.Y = np.asarray(Y, dtype=float)
        self.X = np.asarray(X, dtype=float)
        self._signals = {k: (np.asarray(v[0], dtype=np.intp), tuple(v[1]), v[2])
                         for k, v in signals.items()}
        self._states = {k: (int(a), int(b)) for k, (a, b) in states.items()}
        self.state_names = list(state_names)
        self.meta: dict[str, Any] = dict(meta or {})
        #: the run's zero-crossing events, in order: ``(t, block, guard)``
        self.events: list[tuple[float, str, str]] = [
            (float(t), str(b), str(g)) for t, b, g in (events or ())]

    # -- access ----------------------------------------------------------------------------------
    @property
    def signals(self) -> list[str]:
        """Names of the logged signals."""
        return list(self._signals)

    def __contains__(self, name: str) -> bool:
        base = name.partition("[")[0]
        return name in self._signals or base in self._signals

    def __getitem__(self, name: str) -> np.ndarray:
        base, sel = name, None
        # A signal logged with a selection (log=["m.y[1]"]) is stored under that very name.
        if name.endswith("]") and "[" in name and name not in self._signals:
            base, _, rest = name.partition("[")
            sel = rest[:-1]
        if base not in self._signals:
            from blocksim.errors import suggest

            raise KeyError(f"no logged signal {base!r}" + suggest(base, self._signals))
        idx, shape, _ = self._signals[base]
        if sel is None:
            return self.Y[:, idx].reshape((len(self.t), *shape))
        from blocksim.model.selection import parse_selection

        pick = list(parse_selection(sel, idx.size, f"signal {name!r}"))
        data = self.Y[:, idx[pick]]
        return data[:, 0] if len(pick) == 1 else data

    def flat(self, name: str) -> np.ndarray:
        """Signal ``name`` as ``(len(t), elements)`` (also for a result with no samples)."""
        data = self[name]
        return data.reshape(len(self.t), int(np.prod(data.shape[1:], dtype=int)))

    def unit(self, name: str) -> str | None:
        """Declared unit of a signal."""
        return self._signals[name if name in self._signals else name.partition("[")[0]][2]

    def state(self, block: str) -> np.ndarray:
        """States of ``block``, shape ``(len(t), n)``."""
        a, b = self._states[block]
        return self.X[:, a:b]

    def at(self, name: str, time: float) -> np.ndarray:
        """Value of a signal at the logged sample nearest ``time``."""
        k = int(np.argmin(np.abs(self.t - time)))
        return self[name][k]

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        span = f"{self.t[0]:g}..{self.t[-1]:g} s" if len(self.t) else "empty"
        status = self.meta.get("status", "ok")
        return (f"<SimulationResult {self.meta.get('diagram', '')}: {len(self.t)} samples, "
                f"{span}, {len(self._signals)} signals, {status}>")

    # -- files -----------------------------------------------------------------------------------
    def layout(self) -> rf.Layout:
        """The result's layout as plain JSON data (what every file format stores beside the
        arrays): signals (name -> columns, shape, unit), states, state names, metadata."""
        return {
            "signals": {k: [v[0].tolist(), list(v[1]), v[2]] for k, v in self._signals.items()},
            "states": self._states,
            "state_names": self.state_names,
            "meta": jsonable(self.meta),
            **({"events": [list(e) for e in self.events]} if self.events else {}),
        }

    def save(self, path: str | os.PathLike, *, compress: bool | None = None) -> Path:
        """Write the result atomically (a temporary file renamed into place); the format is
        the suffix's (:data:`~blocksim.run.result_files.SUPPORTED`):

        - ``.npz`` (also a path without a suffix, which gets ``.npz``): numpy's archive;
        - ``.mat``: a MAT 5 file (:func:`scipy.io.savemat`) that MATLAB, Octave and
          :func:`scipy.io.loadmat` read: ``t``, ``Y``, ``X``, a struct ``signals`` with one
          field per signal and the cell array ``signal_names`` of their real names;
        - ``.h5`` / ``.hdf5``: HDF5 through h5py (``pip install 'blocksim[hdf5]'``), for long
          runs: chunked datasets, read in parts by any HDF5 tool, no 2 GB limit of MAT 5;
        - ``.csv``: :meth:`to_csv` of every signal, with units (no states).

        Every kind except CSV is read back exactly by :meth:`load`; any other suffix raises
        :class:`~blocksim.run.result_files.ResultFormatError` naming the supported ones.

        ``compress``: for npz, deflate the arrays (``np.savez_compressed``) or store them as
        they are (``np.savez``); for HDF5, gzip the datasets (default off). The npz default
        compresses results under :data:`COMPRESS_BELOW` bytes and stores larger ones
        uncompressed: simulation samples are noisy float64 that deflate only by a factor of
        about 1.4, at about 30 MB/s — the main job's 38 MB results took 1.2 s each to
        compress and 0.03 s to store.
        """
        path = Path(path)
        suffix = rf.suffix_of(path, "save")
        if path.suffix == "":
            path = path.with_suffix(".npz")
        if suffix == ".csv":
            return self.to_csv(path, units=True)
        if suffix == ".mat":
            rf.write_mat(path, self.t, self.Y, self.X, self.layout(),
                         {n: self.flat(n) for n in self._signals})
            return path
        if suffix in (".h5", ".hdf5"):
            rf.write_hdf5(path, self.t, self.Y, self.X, self.layout(), bool(compress))
            return path
        if compress is None:
            compress = self.t.nbytes + self.Y.nbytes + self.X.nbytes < COMPRESS_BELOW
        writer = np.savez_compressed if compress else np.savez
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            writer(fh, t=self.t, Y=self.Y, X=self.X,
                   layout=np.array(json.dumps(self.layout())))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SimulationResult:
        """Read a file written by :meth:`save` or :meth:`to_csv` (by its suffix).

        A CSV gives ``t`` and its signals with the values of the text (``%.10g``): columns
        ``name[0]``, ``name[1]``, ... become the vector signal ``name``, a header
        ``name [unit]`` its unit; it holds no states.

        Raises:
            ResultFormatError: an unknown suffix (the supported ones are named), or a file
                that is not a result of that kind.
            FileNotFoundError: there is no such file.
            ImportError: an HDF5 file without h5py installed.
        """
        path = Path(path)
        suffix = rf.suffix_of(path, "load")
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such result file")
        if suffix == ".csv":
            t, Y, layout = rf.read_csv(path)
            X = np.zeros((len(t), 0))
        elif suffix == ".mat":
            t, Y, X, layout = rf.read_mat(path)
        elif suffix in (".h5", ".hdf5"):
            t, Y, X, layout = rf.read_hdf5(path)
        else:
            try:
                with np.load(path, allow_pickle=False) as z:
                    layout = json.loads(str(z["layout"]))
                    t, Y, X = z["t"], z["Y"], z["X"]
            except Exception as e:  # noqa: BLE001 - zip and npy readers raise many kinds
                raise ResultFormatError(f"{path}: cannot be read as a result (npz): "
                                        f"{type(e).__name__}: {e}") from None
        return cls(t, Y, X,
                   {k: (v[0], tuple(v[1]), v[2]) for k, v in layout["signals"].items()},
                   {k: tuple(v) for k, v in layout["states"].items()},
                   layout["state_names"], layout["meta"],
                   [tuple(e) for e in layout.get("events", ())])

    def to_pandas(self, names: Iterable[str] | None = None) -> Any:
        """A :class:`pandas.DataFrame` of the given (default all) signals: one column per
        signal element (the names of :meth:`columns`), indexed by ``t``.

        Raises:
            ImportError: pandas is not installed (it is optional: ``pip install pandas``).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("SimulationResult.to_pandas() needs pandas, which is not "
                              "installed: pip install pandas") from None
        cols = self.columns(names)
        t = cols.pop("t")
        return pd.DataFrame(cols, index=pd.Index(t, name="t"))

    def columns(self, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Flat columns ``{"t": ..., "plant.x[0]": ...}`` for the given (default all) signals."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for name in names if names is not None else self._signals:
            data = self.flat(name)
            if data.shape[1] == 1:
                cols[name] = data[:, 0]
            else:
                for j in range(data.shape[1]):
                    cols[f"{name}[{j}]"] = data[:, j]
        return cols

    def to_csv(self, path: str | os.PathLike, names: Iterable[str] | None = None,
               columns: Mapping[str, np.ndarray] | None = None, *, units: bool = False) -> Path:
        """Write a CSV (atomically, ``%.10g``): ``t`` then one column per signal element
        (``name``, or ``name[j]`` for the elements of a vector), read back by :meth:`load`.

        ``columns`` overrides the default columns (e.g. renamed, derived ones). ``units``:
        head each column of a signal with a declared unit ``name [unit]`` (and ``t [s]``).
        """
        cols = dict(columns) if columns is not None else self.columns(names)
        if not units or columns is not None:
            return write_csv(path, cols)
        unit_of = {"t": "s"}
        for name in cols:
            if name != "t":
                base = name if name in self._signals else name.rpartition("[")[0]
                unit_of[name] = self._signals[base][2] if base in self._signals else None
        header = rf.csv_header(list(cols), unit_of)
        return write_csv(path, dict(zip(header, cols.values(), strict=True)))

    # -- plotting ---------------------------------------------------------------------------------
    def plot(self, *names: str, ax: Any = None, labels: Iterable[str] | None = None,
             title: str | None = None, **kwargs: Any) -> Any:
        """Plot signals against time on one axis (matplotlib); returns the axis."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(7, 3.5))
        labels = list(labels) if labels is not None else list(names)
        for name, label in zip(names, labels, strict=True):
            data = self[name].reshape(len(self.t), -1)
            for j in range(data.shape[1]):
                lab = label if data.shape[1] == 1 else f"{label}[{j}]"
                ax.plot(self.t, data[:, j], label=lab, **kwargs)
        unit = {self.unit(n) for n in names} - {None}
        ax.set_xlabel("t [s]")
        if len(unit) == 1:
            ax.set_ylabel(f"[{unit.pop()}]")
        if title:
            ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        return ax


def write_csv(path: str | os.PathLike, cols: Mapping[str, np.ndarray]) -> Path:
    """Write equal-length columns to a CSV file atomically (``%.10g``).

    A header line of the names, then one line per sample. The text is the same, byte for
    byte, as ``np.savetxt(..., delimiter=",", fmt="%.10g")`` writes. Tables of at least
    ``csvtext.COMPILED_MIN`` values are formatted by the compiled formatter of
    :mod:`blocksim.run.csvtext` when numba is installed (the same bytes, about a fifth of the
    time); the others, and every table without numba, a block of rows per ``%`` operation.
    """
    from blocksim.run import csvtext

    path = Path(path)
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names]) if names \
        else np.empty((0, 0))
    compiled = data.size >= csvtext.COMPILED_MIN and csvtext.available()
    row = ",".join(["%.10g"] * len(names)) + "\n"
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write((",".join(names) + "\n").encode("utf-8"))
        for i in range(0, len(data), CSV_CHUNK_ROWS):
            block = data[i:i + CSV_CHUNK_ROWS]
            text = csvtext.format_rows(block) if compiled else None  # None: no numba
            if text is None:
                # tolist(): Python floats format faster than numpy scalars.
                text = ((row * len(block)) % tuple(block.ravel().tolist())).encode("ascii")
            fh.write(text)
    return path


def jsonable(v: Any) -> Any:
    """``v`` as plain JSON data: arrays as lists, numpy scalars as numbers, inf/nan as text."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    return v
