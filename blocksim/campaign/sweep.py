"""``blocksim sweep``: run a campaign's missing chunks, store each one, report.

Chunks run on one of three executors, all driving the same task
(:func:`~blocksim.campaign.execute.execute_chunk`):

* a local :class:`concurrent.futures.ProcessPoolExecutor` (the default; ``--workers N``,
  default ``os.cpu_count()``), whose workers report each finished case on a queue for the
  progress bar;
* a Dask cluster (``--scheduler tcp://host:8786``, or ``--scheduler local`` for an embedded
  ``LocalCluster``), when Dask is installed (``pip install blocksim[dask]``);
* the calling process itself (``--workers 0``: for debugging and profiling).

Only this (parent) process writes to the output folder: workers return their results, and each
finished chunk is written atomically as it arrives. An interruption (Ctrl-C, SIGTERM, SIGKILL,
a lost worker) therefore loses at most the chunks that were running; the same command resumes.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from blocksim.campaign.execute import (
    ERROR,
    FAIL,
    OK,
    Case,
    CaseResult,
    ChunkSpec,
    execute_chunk,
    run_chunk,
)
from blocksim.campaign.report import format_summary, summarize, write_plots, write_summary
from blocksim.campaign.spec import Campaign, Plan
from blocksim.campaign.store import CampaignStore
from blocksim.errors import BlocksimError, DiagramError
from blocksim.startup import sigint_blocked

#: Exit codes of ``blocksim sweep``.
EXIT_OK, EXIT_CASES, EXIT_INPUT, EXIT_WORKERS, EXIT_INTERRUPT = 0, 1, 2, 3, 130

OnCase = Callable[[int, int], None]  # (case index, status)
OnChunk = Callable[[int, list[CaseResult]], None]
Work = Sequence[tuple[int, Sequence[Case]]]


class WorkersLost(BlocksimError):
    """The executor failed (a worker process died, the scheduler went away)."""


class DaskMissing(DiagramError):
    """``--scheduler`` was given but Dask is not installed (a usage error: exit 2)."""


# -- executors ------------------------------------------------------------------------------------
class InProcess:
    """Runs the chunks one after the other in this process (``--workers 0``)."""

    label = "this process (--workers 0)"

    def run(self, spec: ChunkSpec, work: Work, on_case: OnCase, on_chunk: OnChunk) -> None:
        for k, cases in work:
            on_chunk(k, run_chunk(spec, cases, lambda r: on_case(r.index, r.status)))


class LocalPool:
    """A local ``ProcessPoolExecutor`` of ``workers`` processes (spawned, not forked: a fork
    of a process holding threads and open files is fragile, and spawn behaves the same on
    every platform)."""

    def __init__(self, workers: int):
        self.workers = workers
        self.label = f"a local pool of {workers} worker process{'es' if workers != 1 else ''}"

    def run(self, spec: ChunkSpec, work: Work, on_case: OnCase, on_chunk: OnChunk) -> None:
        import multiprocessing as mp
        import queue as _queue
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        from blocksim.campaign.execute import worker_init

        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        pids: set[int] = set()

        def drain() -> None:
            while True:
                try:
                    kind, a, b = q.get_nowait()
                except _queue.Empty:
                    return
                if kind == "hello":
                    pids.add(int(a))
                elif kind == "case":
                    on_case(int(a), int(b))

        finished = False
        # Workers start with SIGINT blocked (a mask survives exec): a Ctrl-C to the process
        # group would make a starting one print a traceback. The parent gets it after.
        with sigint_blocked():
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                       initializer=worker_init, initargs=(q,))
        try:
            with sigint_blocked():
                pending = {pool.submit(execute_chunk, spec, k, list(cases))
                           for k, cases in work}
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                drain()
                for f in done:
                    try:
                        k, results = f.result()
                    except BrokenProcessPool as e:
                        raise WorkersLost(f"a worker process died ({e}); the chunks finished "
                                          "so far are saved: run the same command to resume") \
                            from None
                    on_chunk(k, results)
            drain()
            finished = True
        finally:
            if finished:
                pool.shutdown(wait=True)
            else:
                # Interrupted or failed: stop the workers now rather than after their chunk.
                drain()
                # Also those still starting (no hello yet), which would fail loudly on the queue.
                pids.update(c.pid for c in mp.active_children() if c.pid is not None)
                for pid in pids:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.kill(pid, signal.SIGTERM)
                pool.shutdown(wait=False, cancel_futures=True)
                # Reap them (active_children joins the finished ones), so that no zombie is
                # left behind where the init process does not reap orphans.
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline and any(
                        c.pid in pids for c in mp.active_children()):
                    time.sleep(0.05)
            q.close()


def require_dask() -> None:
    """Raise :class:`DaskMissing` (with what to install) unless Dask's scheduler imports."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise DaskMissing("--scheduler needs Dask's distributed scheduler, which is not "
                          "installed: pip install 'blocksim[dask]' (or 'dask[distributed]'), "
                          "or leave --scheduler out to use the local process pool") from None


class DaskCluster:
    """A Dask cluster: ``address`` of a running scheduler, or ``"local"`` for a
    ``LocalCluster`` of ``workers`` single-threaded worker processes."""

    def __init__(self, address: str, workers: int):
        require_dask()
        self.address = address
        self.workers = workers
        self.label = (f"a Dask LocalCluster of {workers} worker{'s' if workers != 1 else ''}"
                      if address == "local" else f"the Dask scheduler at {address}")

    def run(self, spec: ChunkSpec, work: Work, on_case: OnCase, on_chunk: OnChunk) -> None:
        import logging

        from distributed import Client, LocalCluster, as_completed

        cluster = None
        try:
            if self.address == "local":
                cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                       processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR)
                client = Client(cluster)
            else:
                client = Client(self.address, timeout="20s")
        except (OSError, TimeoutError) as e:
            if cluster is not None:
                cluster.close()
            raise WorkersLost(f"cannot reach the Dask scheduler at {self.address}: {e}") \
                from None
        futures: list[Any] = []
        finished = False
        try:
            # One copy of the spec (the diagram text, metric settings) per worker, not per task.
            spec_f = client.scatter(spec, broadcast=True)
            futures = [client.submit(execute_chunk, spec_f, k, list(cases), pure=False)
                       for k, cases in work]
            for fut in as_completed(futures):
                try:
                    k, results = fut.result()
                except Exception as e:  # noqa: BLE001 - KilledWorker, lost connection...
                    raise WorkersLost(f"Dask task failed: {type(e).__name__}: {e}; the chunks "
                                      "finished so far are saved: run the same command to "
                                      "resume") from None
                for r in results:
                    on_case(r.index, r.status)
                on_chunk(k, results)
            finished = True
        finally:
            if not finished and futures:
                client.cancel(futures)
            client.close()
            if cluster is not None:
                cluster.close()


def make_executor(scheduler: str | None, workers: int | None, n_chunks: int
                  ) -> InProcess | LocalPool | DaskCluster:
    """The executor for the command-line options (workers capped at the chunks to do)."""
    n = (os.cpu_count() or 1) if workers is None else workers
    if n < 0:
        raise DiagramError(f"--workers must be 0 or more, got {n}")
    if scheduler is not None:
        return DaskCluster(scheduler, max(1, min(n or 1, n_chunks)))
    if n == 0:
        return InProcess()
    return LocalPool(max(1, min(n, n_chunks)))


# -- progress -------------------------------------------------------------------------------------
class SweepProgress:
    """A one-line progress bar on ``stream``: runs done, runs/s of this sweep, time left."""

    def __init__(self, total: int, done_before: int, *, stream: TextIO, enabled: bool,
                 width: int = 28):
        self.total = total
        self.before = done_before
        self.stream = stream
        self.enabled = enabled
        self.width = width
        self.start = time.perf_counter()
        self.seen: dict[int, int] = {}
        self._last = 0.0
        self.shown = False

    @property
    def runs(self) -> int:
        """Runs finished in this sweep."""
        return len(self.seen)

    def case(self, index: int, status: int) -> None:
        """One case finished (reported again with its chunk: counted once)."""
        self.seen[index] = status
        self._render()

    def chunk(self, results: Sequence[CaseResult]) -> None:
        """A chunk finished and was written."""
        for r in results:
            self.seen[r.index] = r.status
        self._render(force=True)

    def _render(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.25:
            return
        self._last = now
        done = self.before + self.runs
        frac = done / self.total if self.total else 1.0
        elapsed = now - self.start
        rate = self.runs / elapsed if elapsed > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else math.inf
        eta = "?" if not math.isfinite(left) else (f"{left:.0f} s" if left < 120 else
                                                   f"{left / 60:.1f} min" if left < 7200 else
                                                   f"{left / 3600:.1f} h")
        n_fail = sum(1 for s in self.seen.values() if s == FAIL)
        n_err = sum(1 for s in self.seen.values() if s == ERROR)
        bar = "#" * int(round(frac * self.width))
        self.stream.write(f"\r[{bar:.<{self.width}}] {done}/{self.total} runs {100 * frac:5.1f}%"
                          f"  {rate:.3g} runs/s  {eta} left  failed {n_fail}  errors {n_err} ")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the bar's line."""
        if self.shown:
            self._render(force=True)
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False


class _TermAsInterrupt:
    """SIGTERM raises KeyboardInterrupt while a sweep runs, so ``kill PID`` stops it as
    cleanly as Ctrl-C (the workers are stopped, finished chunks are already on disk)."""

    def __enter__(self) -> None:
        self.old = None
        if threading.current_thread() is threading.main_thread():
            def handler(signum: int, frame: Any) -> None:
                raise KeyboardInterrupt

            self.old = signal.signal(signal.SIGTERM, handler)

    def __exit__(self, *exc: Any) -> None:
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


# -- the command ----------------------------------------------------------------------------------
def sweep(campaign_file: str | os.PathLike, *, out: str | os.PathLike | None = None,
          workers: int | None = None, scheduler: str | None = None,
          chunk_size: int | None = None, limit: int | None = None, restart: bool = False,
          progress: str = "auto", plots: bool = True, fast: bool | None = None,
          echo: Callable[[str], None] = print, stream: TextIO | None = None,
          allow_paths: Sequence[str | os.PathLike] = ()) -> int:
    """Run (or resume) a campaign and report; returns the exit code.

    Args:
        out: output folder (default ``out/<campaign name>``).
        workers: local worker processes (default ``os.cpu_count()``; 0: this process), or
            the size of an embedded Dask ``LocalCluster``.
        scheduler: a Dask scheduler address, or ``"local"`` for a ``LocalCluster``.
        chunk_size: cases per chunk (default: the file's, else 8). Must match the existing
            results of the output folder.
        limit: only the first ``limit`` cases (the report says how many of how many).
        restart: discard the output folder's existing results (also another campaign's).
        progress: ``auto`` (a bar on a terminal), ``always`` or ``never``.
        allow_paths: folders outside the campaign file's own from which the diagram and its
            subsystem files may be read (``--allow-path``).
        fast: ``True`` requires the compiled fast path, ``False`` the plain path, ``None``
            the default (the fast path when numba is installed and every block compiles).
            Passed to the workers as ``BLOCKSIM_FAST`` in their environment, which local
            pools and an embedded ``LocalCluster`` inherit (a remote cluster's workers keep
            their own).

    Exit codes: 0 every case ran and met every criterion; 1 some case failed a criterion or
    raised (the campaign still finished); 2 bad campaign file or arguments; 3 the workers or
    the scheduler failed; 130 interrupted. After 3 or 130 the same command resumes.
    """
    stream = stream or sys.stderr
    if limit is not None and limit < 1:
        raise DiagramError(f"--limit must be a positive number of cases, got {limit}")
    if chunk_size is not None and chunk_size < 1:
        raise DiagramError(f"--chunk-size must be positive, got {chunk_size}")
    if scheduler is not None:
        require_dask()  # before anything else: even a resumed, complete campaign
    campaign = Campaign.read(campaign_file, allow_paths=allow_paths)
    plan = campaign.plan(chunk_size)
    out_dir = Path(out) if out is not None else Path("out") / campaign.name
    store = CampaignStore(out_dir)
    store.lock()
    try:
        store.prepare(plan, restart=restart)
        with _fast_env(fast), _TermAsInterrupt():  # SIGTERM from here on: as Ctrl-C
            return _run(plan, store, workers=workers, scheduler=scheduler, limit=limit,
                        progress=progress, plots=plots, echo=echo, stream=stream)
    finally:
        store.unlock()


class _fast_env:  # noqa: N801  (used like a function)
    """``BLOCKSIM_FAST`` set for the duration of a sweep (``None``: left as it is).

    The environment, not :func:`blocksim.run.paths.fast_default`, because worker processes
    inherit an environment but not the parent's context variables.
    """

    def __init__(self, fast: bool | None):
        self.fast = fast

    def __enter__(self) -> None:
        self.old = os.environ.get("BLOCKSIM_FAST")
        if self.fast is not None:
            os.environ["BLOCKSIM_FAST"] = "1" if self.fast else "0"

    def __exit__(self, *exc: Any) -> None:
        if self.fast is None:
            return
        if self.old is None:
            os.environ.pop("BLOCKSIM_FAST", None)
        else:
            os.environ["BLOCKSIM_FAST"] = self.old


def _warm_compile(spec: ChunkSpec, echo: Callable[[str], None]) -> None:
    """Build the compiled plan here, once, before the workers start.

    It lands in the disk cache, from which every local worker then loads it in a fraction of
    a second; otherwise each worker would compile the same plan at the same time, at the start
    of its first chunk. Nothing is said or done when the fast path is off or unavailable
    (the workers then run the plain path, and report why as they would anyway).
    """
    import warnings

    from blocksim.errors import FastPathWarning
    from blocksim.run.paths import choose_path, default_fast

    if default_fast() is False:
        return
    t0 = time.perf_counter()
    try:
        model = spec.build()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FastPathWarning)
            plan, meta = choose_path(model, None, spec.solver.get("solver", "rk4"))
    except Exception:  # noqa: BLE001 - the workers meet and report the same problem
        return
    if plan is not None:
        echo(f"compiled plan ready in {time.perf_counter() - t0:.1f} s (cache "
             f"{meta.get('cache', '?')}); workers load it from the disk cache")


def _run(plan: Plan, store: CampaignStore, *, workers: int | None, scheduler: str | None,
         limit: int | None, progress: str, plots: bool, echo: Callable[[str], None],
         stream: TextIO) -> int:
    chunks = list(store.iter_done(plan, limit))
    todo = [(k, first, count) for k, first, count, done in chunks if not done]
    n_planned = sum(c for _, _, c, _ in chunks)
    n_todo = sum(c for _, _, c in todo)
    sets = ", ".join(f"{s.name} {s.count}" for s in plan.sets)
    echo(f"campaign {plan.campaign.name}: {len(plan.cases)} cases ({sets}) in "
         f"{plan.n_chunks} chunks of {plan.chunk_size}; diagram {plan.spec.diagram_source}, "
         f"t_end {plan.spec.t_end:g} s, {plan.spec.solver.get('solver')}"
         + (f"; --limit {limit}: the first {n_planned} cases" if limit is not None else ""))
    timing: dict[str, Any] = {"runs_computed": 0}
    interrupted = lost = None
    if todo:
        _warm_compile(plan.spec, echo)
        executor = make_executor(scheduler, workers, len(todo))
        echo(f"output {store.out}: {len(chunks) - len(todo)} of {len(chunks)} chunks done, "
             f"computing {len(todo)} ({n_todo} cases) on {executor.label}")
        enabled = progress == "always" or (progress == "auto" and stream.isatty())
        bar = SweepProgress(n_planned, n_planned - n_todo, stream=stream, enabled=enabled)
        first_of = {k: first for k, first, _ in todo}
        walls: list[float] = []

        def on_chunk(k: int, results: list[CaseResult]) -> None:
            store.write_chunk(plan, k, first_of[k], results)
            counts = {s: sum(1 for r in results if r.status == s) for s in (OK, FAIL, ERROR)}
            wall = sum(r.wall for r in results)
            walls.extend(r.wall for r in results)
            store.log(f"computed chunk {k} (cases {first_of[k]}-{first_of[k] + len(results) - 1}"
                      f"): {counts[OK]} ok, {counts[FAIL]} failed criteria, {counts[ERROR]} "
                      f"errors; {wall:.1f} s of runs")
            bar.chunk(results)

        work = [(k, plan.cases[first:first + count]) for k, first, count in todo]
        t0 = time.perf_counter()
        try:
            executor.run(plan.spec, work, bar.case, on_chunk)
        except KeyboardInterrupt:
            interrupted = True
        except WorkersLost as e:
            lost = e
        finally:
            bar.close()
        elapsed = time.perf_counter() - t0
        timing = {"runs_computed": len(walls), "elapsed": elapsed,
                  "runs_per_s": len(walls) / elapsed if elapsed > 0 else None,
                  "mean_case_wall": sum(walls) / len(walls) if walls else None,
                  "executor": executor.label}
        if interrupted or lost:
            saved = sum(1 for *_, d in store.iter_done(plan, limit) if d)
            what = "interrupted" if interrupted else f"stopped: {lost}"
            echo(f"{what}; {saved} of {len(chunks)} chunks are saved in {store.out}: run the "
                 "same command again to compute the rest")
            store.log(f"sweep {'interrupted' if interrupted else 'stopped (workers lost)'} "
                      f"with {saved} of {len(chunks)} chunks saved")
            return EXIT_INTERRUPT if interrupted else EXIT_WORKERS
    else:
        echo(f"output {store.out}: all {len(chunks)} chunks are done; nothing to compute")
    data = store.load(plan, limit)
    summary = summarize(plan, data, limit=limit, timing=timing)
    written = [write_summary(store.out, summary)]
    if plots:
        written += write_plots(store.out, plan, data, summary)
    echo(format_summary(summary))
    echo("wrote " + ", ".join(str(p) for p in written))
    good = summary["n_ok"] == summary["n_done"] == summary["n_planned"]
    return EXIT_OK if good else EXIT_CASES


__all__ = ["DaskCluster", "DaskMissing", "EXIT_CASES", "EXIT_INPUT", "EXIT_INTERRUPT",
           "EXIT_OK", "EXIT_WORKERS", "InProcess", "LocalPool", "SweepProgress", "WorkersLost",
           "make_executor", "sweep"]
