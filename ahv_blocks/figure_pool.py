"""Figs. 3-19 drawn in worker processes while the main job's runs go on.

matplotlib holds the GIL, so a thread would not draw beside the simulations: each worker is a
process that owns a share of the figures. It is a fresh interpreter (``python -I``, the
parent's module path given on its command line), started by :mod:`subprocess` rather than
:mod:`multiprocessing`: nothing of the caller's main script is imported again, so a plain
script calling :func:`ahv_blocks.scenario.run_scenario` needs no ``__main__`` guard. A worker
imports matplotlib while the main process builds the model, draws each run's lines into its
figures as the run arrives (:meth:`FigurePool.add`), and lays out and writes its PNGs when
told that the last run is in (:meth:`FigurePool.finish`, which names the folder). Messages
are pickles on the worker's stdin and stdout. The PNGs are those of
:func:`ahv_blocks.figures.plot_figures` for the same runs.
"""

from __future__ import annotations

import contextlib
import pickle
import queue as _queue
import signal
import subprocess
import sys
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.startup import sigint_blocked

from .figures import FIGURES

#: Worker processes (the machine the main job is timed on has 2 cores).
WORKERS = 2
#: Seconds to wait for a worker's PNGs after the last run, and for a worker to stop.
FINISH_TIMEOUT_S = 300.0
STOP_TIMEOUT_S = 5.0

#: What a worker runs: the parent's module path first, then :func:`serve`.
_BOOT = ("import sys; sys.path[:0] = sys.argv[2:]; "
         "from ahv_blocks.figure_pool import serve; serve(sys.argv[1])")


class FigureError(RuntimeError):
    """A figure worker failed (its message names the error)."""


def _shares(numbers: list[int], workers: int) -> list[list[int]]:
    """Figure numbers dealt to ``workers`` by their number of axes, heaviest first."""
    from .figures import figure_rows

    shares: list[list[int]] = [[] for _ in range(workers)]
    load = [0] * workers
    for num in sorted(numbers, key=lambda n: -figure_rows(n)):
        k = load.index(min(load))
        shares[k].append(num)
        load[k] += figure_rows(num)
    return [sorted(s) for s in shares if s]


def serve(numbers: str) -> None:
    """A worker's loop over the pickles on stdin (``numbers``: its figures, comma-separated):
    ``("run", label, cols)`` draws a run, ``("finish", folder)`` writes the PNGs and answers
    ``("ok", paths)`` on stdout (or ``("error", message)``), ``("stop",)`` or the end of
    stdin (the parent has gone) ends it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles interrupts
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_SETMASK, set())
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write into the answers

    def answer(msg: tuple) -> None:
        pickle.dump(msg, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    try:
        from .figures import add_run, finish_figure, new_figure

        figs = {num: new_figure(num) for num in map(int, numbers.split(","))}
        n_runs = 0
        while True:
            msg = pickle.load(inp)
            if msg[0] == "run":
                _tag, label, cols = msg
                for num, (_fig, axes) in figs.items():
                    add_run(num, axes, n_runs, label, cols)
                n_runs += 1
            elif msg[0] == "finish":
                folder = Path(msg[1])
                folder.mkdir(parents=True, exist_ok=True)
                answer(("ok", [str(finish_figure(num, fig, axes, folder))
                               for num, (fig, axes) in figs.items()]))
            else:
                return
    except (EOFError, BrokenPipeError):
        return
    except Exception as err:  # noqa: BLE001 - reported to the main process, in words
        with contextlib.suppress(BrokenPipeError, OSError):
            answer(("error", f"{type(err).__name__}: {err}"))


class _Worker:
    """One worker process and the thread that feeds its stdin (so that handing over a run
    never waits for the worker to finish drawing the previous one)."""

    def __init__(self, share: list[int]):
        self.share = share
        self.needs = _columns_of(share)
        path = [p for p in sys.path if p]
        with sigint_blocked():  # a Ctrl-C must not reach a starting interpreter
            self.proc = subprocess.Popen(
                [sys.executable, "-I", "-c", _BOOT, ",".join(map(str, share)), *path],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self.inbox: _queue.Queue = _queue.Queue()
        self.feeder = threading.Thread(target=self._feed, name="ahv-figures-feed", daemon=True)
        self.feeder.start()

    def _feed(self) -> None:
        stdin = self.proc.stdin
        while True:
            msg = self.inbox.get()
            if msg is None:
                break
            try:
                pickle.dump(msg, stdin, protocol=pickle.HIGHEST_PROTOCOL)
                stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                break  # the worker has gone: its answer (or its absence) says why
        with contextlib.suppress(BrokenPipeError, OSError, ValueError):
            stdin.close()

    def send(self, msg: tuple) -> None:
        self.inbox.put(msg)

    def answer(self) -> list[str]:
        result: list[Any] = []

        def read() -> None:
            with contextlib.suppress(EOFError, OSError, pickle.UnpicklingError):
                result.append(pickle.load(self.proc.stdout))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        reader.join(FINISH_TIMEOUT_S)
        if reader.is_alive():
            raise FigureError(f"figure worker {self.share}: no answer in "
                              f"{FINISH_TIMEOUT_S:g} s")
        if not result:
            code = self.proc.wait(STOP_TIMEOUT_S)
            raise FigureError(f"figure worker {self.share} ended (exit code {code})")
        msg = result[0]
        if msg[0] == "error":
            raise FigureError(f"figure worker {self.share}: {msg[1]}")
        return list(msg[1])

    def stop(self) -> None:
        self.inbox.put(("stop",))
        self.inbox.put(None)
        self.feeder.join(STOP_TIMEOUT_S)
        try:
            self.proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class FigurePool:
    """Worker processes drawing Figs. 3-19 (or ``numbers``).

    Use as a context manager: leaving it stops the workers (whether or not :meth:`finish`
    was called). ``add(label, cols)`` after each run, then ``finish(folder)`` for the paths,
    in figure order.
    """

    def __init__(self, numbers: list[int] | None = None, workers: int = WORKERS):
        self.numbers = sorted(numbers or FIGURES)
        self._workers: list[_Worker] = []
        try:
            for share in _shares(self.numbers, max(1, workers)):
                self._workers.append(_Worker(share))
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def add(self, label: str, cols: Mapping[str, np.ndarray]) -> None:
        """Hand a finished run's columns to the workers (each gets the columns it draws);
        returns at once (feeder threads send them)."""
        for w in self._workers:
            w.send(("run", label, {c: np.asarray(cols[c]) for c in w.needs}))

    def finish(self, out_dir: Path) -> list[Path]:
        """Lay out every figure and write it into ``out_dir``; the paths in figure order."""
        for w in self._workers:
            w.send(("finish", str(out_dir)))
        paths = [Path(p) for w in self._workers for p in w.answer()]
        order = {f"{FIGURES[n][0]}.png": i for i, n in enumerate(self.numbers)}
        return sorted(paths, key=lambda p: order[p.name])

    def close(self) -> None:
        """Stop the workers (those that do not stop in time are killed)."""
        for w in self._workers:
            w.stop()
        self._workers = []


def _columns_of(numbers: list[int]) -> tuple[str, ...]:
    from .figures import needed_columns

    return tuple(dict.fromkeys(c for n in numbers for c in needed_columns(n)))
