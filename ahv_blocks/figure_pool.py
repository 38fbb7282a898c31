"""Figs. 3-19 drawn in worker processes while the main job's runs go on.

matplotlib holds the GIL, so a thread would not draw beside the simulations: each worker is a
process that owns a share of the figures. The first worker is a fresh interpreter (``python
-I``, the parent's module path given on its command line), started by :mod:`subprocess`
rather than :mod:`multiprocessing`: nothing of the caller's main script is imported again, so
a plain script calling :func:`ahv_blocks.scenario.run_scenario` needs no ``__main__`` guard.
It imports matplotlib while the main process loads the compiled model, and the other workers
are forks of it once it has (:func:`serve_all`): matplotlib is imported once, not once per
worker. Each worker makes its figures (everything that does not depend on the runs), draws
each run's lines into them as the run arrives (:meth:`FigurePool.add`), and writes its PNGs
when told that the last run is in (:meth:`FigurePool.finish`, which names the folder).
Messages are pickles on pipes: the first worker's stdin and stdout, and a pair of pipes per
forked worker, made by the main process and handed down. The PNGs are those of
:func:`ahv_blocks.figures.plot_figures` for the same runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import queue as _queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from blocksim.startup import sigint_blocked

from .figures import FIGURES

#: Worker processes (the machine the main job is timed on has 2 cores).
WORKERS = 2
#: Seconds to wait for a worker's PNGs after the last run, and for a worker to stop.
FINISH_TIMEOUT_S = 300.0
STOP_TIMEOUT_S = 5.0

#: What the first worker runs: the parent's module path first, then :func:`serve_all`.
_BOOT = ("import sys; sys.path[:0] = sys.argv[2:]; "
         "from ahv_blocks.figure_pool import serve_all; serve_all(sys.argv[1])")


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


def serve_all(spec: str) -> None:
    """The first worker: import matplotlib, fork a worker for each further share, serve the
    first share on stdin and stdout, then end (reaping the forks).

    ``spec`` (JSON): ``[[numbers, null, null], [numbers, read_fd, write_fd], ...]``, a share
    of figure numbers and the pipe ends of its worker (the first one's are stdin and stdout).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles interrupts
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_SETMASK, set())
    shares = json.loads(spec)
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write into the answers
    failure = None
    try:
        from .figures import warm_up

        warm_up()  # before the forks: they start with matplotlib loaded
    except Exception as err:  # noqa: BLE001 - reported to the main process, in words
        failure = f"{type(err).__name__}: {err}"
    children = []
    for k, (numbers, rfd, wfd) in enumerate(shares[1:], start=1):
        pid = os.fork()
        if pid == 0:  # the worker of this share: keeps its own pipes only
            for _n, r, w in shares[k + 1:]:
                os.close(r)
                os.close(w)
            os.close(0)
            os.close(1)
            serve(numbers, os.fdopen(rfd, "rb"), os.fdopen(wfd, "wb"), failure)
            os._exit(0)
        children.append(pid)
        os.close(rfd)
        os.close(wfd)
    serve(shares[0][0], inp, out, failure)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while children:
        children = [p for p in children if os.waitpid(p, os.WNOHANG) == (0, 0)]
        if children and time.monotonic() > deadline:
            for p in children:
                os.kill(p, signal.SIGKILL)
                os.waitpid(p, 0)
            break
        time.sleep(0.01)
    os._exit(0)  # the PNGs are written: no teardown of matplotlib's objects


def serve(numbers: list[int], inp: IO[bytes], out: IO[bytes],
          failure: str | None = None) -> None:
    """A worker's loop over the pickles on ``inp`` for its figures ``numbers``:
    ``("run", label, cols)`` draws a run, ``("finish", folder)`` writes the PNGs and answers
    ``("ok", paths)`` on ``out`` (or ``("error", message)``), ``("stop",)`` or the end of
    ``inp`` (the parent has gone) ends it. ``failure``: the worker could not start (the
    answer to ``finish`` says why)."""

    def answer(msg: tuple) -> None:
        pickle.dump(msg, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    try:
        if failure is not None:
            while pickle.load(inp)[0] == "run":
                pass
            answer(("error", failure))
            return
        from .figures import add_run, finish_figure, new_figure

        figs = {num: new_figure(num) for num in numbers}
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
    """The main process's end of one worker: its pipes and the thread that feeds them (so
    that handing over a run never waits for the worker to finish drawing the previous one).
    ``proc``: the process, for the first worker (the others are its forks)."""

    def __init__(self, share: list[int], stdin: IO[bytes], stdout: IO[bytes],
                 proc: subprocess.Popen | None = None):
        self.share = share
        self.needs = _columns_of(share)
        self.stdin, self.stdout, self.proc = stdin, stdout, proc
        self.inbox: _queue.Queue = _queue.Queue()
        self.feeder = threading.Thread(target=self._feed, name="ahv-figures-feed", daemon=True)
        self.feeder.start()

    def _feed(self) -> None:
        while True:
            msg = self.inbox.get()
            if msg is None:
                break
            try:
                pickle.dump(msg, self.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                break  # the worker has gone: its answer (or its absence) says why
        with contextlib.suppress(BrokenPipeError, OSError, ValueError):
            self.stdin.close()

    def send(self, msg: tuple) -> None:
        self.inbox.put(msg)

    def answer(self) -> list[str]:
        result: list[Any] = []

        def read() -> None:
            with contextlib.suppress(EOFError, OSError, ValueError, pickle.UnpicklingError):
                result.append(pickle.load(self.stdout))

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        reader.join(FINISH_TIMEOUT_S)
        if reader.is_alive():
            raise FigureError(f"figure worker {self.share}: no answer in "
                              f"{FINISH_TIMEOUT_S:g} s")
        if not result:
            if self.proc is None:
                raise FigureError(f"figure worker {self.share} ended without an answer")
            code = self.proc.wait(STOP_TIMEOUT_S)
            raise FigureError(f"figure worker {self.share} ended (exit code {code})")
        msg = result[0]
        if msg[0] == "error":
            raise FigureError(f"figure worker {self.share}: {msg[1]}")
        return list(msg[1])

    def stop(self) -> None:
        """Tell the worker to stop (returns at once)."""
        self.inbox.put(("stop",))
        self.inbox.put(None)

    def wait(self) -> None:
        """Wait for the feeder, and for the process (killed when it does not end in time;
        the first worker reaps its forks, killing those that do not end in time)."""
        self.feeder.join(STOP_TIMEOUT_S)
        if self.proc is not None:
            try:
                self.proc.wait(2 * STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        with contextlib.suppress(OSError):
            self.stdout.close()


def _start(shares: list[list[int]]) -> list[_Worker]:
    """The first worker's process (it forks the others) and the main process's ends of every
    worker's pipes."""
    pipes = [(os.pipe(), os.pipe()) for _ in shares[1:]]  # (to the worker, from it)
    spec = [[shares[0], None, None]] + [[s, to_w[0], from_w[1]]
                                        for s, (to_w, from_w) in zip(shares[1:], pipes,
                                                                      strict=True)]
    path = [p for p in sys.path if p]
    theirs = [fd for to_w, from_w in pipes for fd in (to_w[0], from_w[1])]
    ours = [fd for to_w, from_w in pipes for fd in (to_w[1], from_w[0])]
    try:
        with sigint_blocked():  # a Ctrl-C must not reach a starting interpreter
            proc = subprocess.Popen(
                [sys.executable, "-I", "-c", _BOOT, json.dumps(spec), *path],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                pass_fds=theirs, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    except BaseException:
        for fd in theirs + ours:
            os.close(fd)
        raise
    for fd in theirs:
        os.close(fd)
    workers = [_Worker(shares[0], proc.stdin, proc.stdout, proc)]
    for share, (to_w, from_w) in zip(shares[1:], pipes, strict=True):
        workers.append(_Worker(share, os.fdopen(to_w[1], "wb"), os.fdopen(from_w[0], "rb")))
    return workers


class FigurePool:
    """Worker processes drawing Figs. 3-19 (or ``numbers``).

    Use as a context manager: leaving it stops the workers (whether or not :meth:`finish`
    was called). ``add(label, cols)`` after each run, then ``finish(folder)`` for the paths,
    in figure order.
    """

    def __init__(self, numbers: list[int] | None = None, workers: int = WORKERS):
        self.numbers = sorted(numbers or FIGURES)
        self._workers: list[_Worker] = _start(_shares(self.numbers, max(1, workers)))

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
        for w in self._workers:
            w.wait()
        self._workers = []


def _columns_of(numbers: list[int]) -> tuple[str, ...]:
    from .figures import needed_columns

    return tuple(dict.fromkeys(c for n in numbers for c in needed_columns(n)))
