"""Simulation results: time, logged signals, states, metadata; save, load, CSV, plot."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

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
    ):
        self.t = np.asarray(t, dtype=float)
        self.Y = np.asarray(Y, dtype=float)
        self.X = np.asarray(X, dtype=float)
        self._signals = {k: (np.asarray(v[0], dtype=np.intp), tuple(v[1]), v[2])
                         for k, v in signals.items()}
        self._states = {k: (int(a), int(b)) for k, (a, b) in states.items()}
        self.state_names = list(state_names)
        self.meta: dict[str, Any] = dict(meta or {})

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
    def save(self, path: str | os.PathLike, *, compress: bool | None = None) -> Path:
        """Write ``.npz`` atomically (a temporary file renamed into place).

        ``compress``: deflate the arrays (``np.savez_compressed``), or store them as they are
        (``np.savez``). The default compresses results under :data:`COMPRESS_BELOW` bytes and
        stores larger ones uncompressed: simulation samples are noisy float64 that deflate
        only by a factor of about 1.4, at about 30 MB/s — the main job's 38 MB results took
        1.2 s each to compress and 0.03 s to store. Either kind is read by :meth:`load` (and
        by ``np.load``).
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        layout = {
            "signals": {k: [v[0].tolist(), list(v[1]), v[2]] for k, v in self._signals.items()},
            "states": self._states,
            "state_names": self.state_names,
            "meta": jsonable(self.meta),
        }
        if compress is None:
            compress = self.t.nbytes + self.Y.nbytes + self.X.nbytes < COMPRESS_BELOW
        writer = np.savez_compressed if compress else np.savez
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            writer(fh, t=self.t, Y=self.Y, X=self.X, layout=np.array(json.dumps(layout)))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SimulationResult:
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            layout = json.loads(str(z["layout"]))
            return cls(z["t"], z["Y"], z["X"],
                       {k: (v[0], tuple(v[1]), v[2]) for k, v in layout["signals"].items()},
                       {k: tuple(v) for k, v in layout["states"].items()},
                       layout["state_names"], layout["meta"])

    def columns(self, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Flat columns ``{"t": ..., "plant.x[0]": ...}`` for the given (default all) signals."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for name in names if names is not None else self._signals:
            data = self[name].reshape(len(self.t), -1)
            if data.shape[1] == 1:
                cols[name] = data[:, 0]
            else:
                for j in range(data.shape[1]):
                    cols[f"{name}[{j}]"] = data[:, j]
        return cols

    def to_csv(self, path: str | os.PathLike, names: Iterable[str] | None = None,
               columns: Mapping[str, np.ndarray] | None = None) -> Path:
        """Write a CSV (atomically): ``t`` then one column per signal element.

        ``columns`` overrides the default columns (e.g. renamed, derived ones).
        """
        cols = dict(columns) if columns is not None else self.columns(names)
        return write_csv(path, cols)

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
