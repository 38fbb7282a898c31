"""``blocksim run``: simulate a diagram file (or hand it to its runner) and save the results.

The files of a run (``result.npz``, ``signals.csv``, ``summary.json``; ``failed.npz`` and
``failed.json`` for a failed one) are written all or nothing (:func:`write_outputs`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.cli.common import EXIT_OK, EXIT_SIM, UsageError, load_spec, overrides_of
from blocksim.cli.progress import ProgressBar, progress_factory
from blocksim.errors import DiagramError, SimulationError
from blocksim.files.errors import DiagramFileError
from blocksim.run.events import write_events_csv
from blocksim.run.outputs import OutputFolder, safe_path_component

#: The files ``blocksim run`` writes into its folder (replaced or dropped by the next run).
RUN_FILES = ("result.npz", "signals.csv", "summary.json", "failed.npz", "failed.json",
             "events.csv")
FAILURE_FILES = ("failed.npz", "failed.json")


def write_outputs(out_dir: Path, files: dict[str, Callable[[Path], Any]], *,
                  keep_old: bool = False) -> list[Path]:
    """Write ``files`` (name -> writer of that path) as the new content of ``out_dir``.

    The set appears whole or not at all (:class:`~blocksim.run.outputs.OutputFolder`): a run
    that fails or is interrupted while writing leaves the previous files untouched.
    ``keep_old``: keep the previous run's files too (a failure's files go next to them);
    otherwise the previous run's files that are not rewritten are dropped. Files in
    ``out_dir`` that ``blocksim run`` did not write are always kept.
    """
    with OutputFolder(out_dir, owned=RUN_FILES + tuple(files)) as out:
        if keep_old:
            out.carry_all(exclude=files)
        for name, write in files.items():
            write(out.path / name)
    return [out.target / name for name in files]


def signal_stats(result: Any) -> dict[str, Any]:
    """Final, min and max value (and unit) of every signal of ``result``."""
    stats: dict[str, Any] = {}
    for name in result.signals:
        data = np.asarray(result[name], dtype=float).reshape(len(result.t), -1)
        if data.size == 0:
            continue

        def plain(a: np.ndarray) -> Any:
            vals = [float(x) if math.isfinite(x) else str(x) for x in a]
            return vals[0] if len(vals) == 1 else vals

        finite = np.where(np.isfinite(data), data, np.nan)
        with np.errstate(all="ignore"):
            lo = np.nanmin(finite, axis=0) if np.isfinite(finite).any() else finite[0]
            hi = np.nanmax(finite, axis=0) if np.isfinite(finite).any() else finite[0]
        stats[name] = {"final": plain(data[-1]), "min": plain(lo), "max": plain(hi),
                       "unit": result.unit(name)}
    return stats


def summary_json(spec: Any, result: Any, *, param_set: str | None, overrides: dict[str, Any],
                 status: str, error: SimulationError | None = None) -> dict[str, Any]:
    """The content of ``summary.json`` (or ``failed.json``) of a run."""
    from blocksim.run.results import jsonable

    meta = jsonable(result.meta)
    out = {"diagram": spec.name, "file": spec.source, "status": status,
           "param_set": param_set, "overrides": jsonable(overrides),
           "samples": len(result.t),
           "t_first": float(result.t[0]) if len(result.t) else None,
           "t_last": float(result.t[-1]) if len(result.t) else None,
           "run": meta, "signals": signal_stats(result) if len(result.t) else {}}
    if error is not None:
        out["error"] = {"message": str(error), "time": error.time, "block": error.block,
                        "port": error.port}
    return out


def json_writer(data: dict[str, Any]) -> Callable[[Path], None]:
    """A writer of ``data`` as JSON, for :func:`write_outputs`."""
    def write(p: Path) -> None:
        p.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")

    return write



def cmd_run(args: argparse.Namespace) -> int:
    """Simulate with the file's settings, or hand over to the file's registered runner.

    ``--fast``/``--no-fast`` reach every simulation of the run, the runner's too, through
    :func:`blocksim.run.paths.fast_default`.
    """
    from blocksim.errors import FastPathWarning
    from blocksim.run.paths import fast_default

    # Without --fast/--no-fast the process default stands: $BLOCKSIM_FAST, else "auto".
    mode = args.fast
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, FastPathWarning):
            print(f"blocksim: note: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings(), (
            contextlib.nullcontext() if mode is None else fast_default(mode)):
        warnings.showwarning = show
        return _run_command(args)


def _run_command(args: argparse.Namespace) -> int:
    spec = load_spec(args)
    overrides = overrides_of(args)
    # --t-end too: RunSettings.check() then judges the horizon the run will use.
    spec = spec.with_solver(method=args.solver, dt=args.dt, log_dt=args.log_dt,
                            t_end=args.t_end, max_rhs=args.max_rhs)
    if args.out:
        out_dir = Path(args.out)
    else:
        out_dir = Path("out") / safe_path_component(spec.name, f"{spec.source}: [diagram] name")
    make_bar = progress_factory(args.progress)
    if spec.runner is not None and not args.no_runner:
        entry = spec.runner_entry()
        spec.build(args.param_set, overrides)  # fail early, with the file's messages
        out_dir.mkdir(parents=True, exist_ok=True)
        bar_holder: list[ProgressBar] = []

        def progress(t: float, _h=bar_holder) -> None:
            if not _h:
                s = spec.solver_settings(args.param_set, overrides)
                bar = make_bar(s.t_start, args.t_end or s.t_end or 1.0, "")
                if bar is None:
                    return
                _h.append(bar)
            _h[0](t)

        print(f"{spec.source}: running scenario runner '{entry.name}' -> {out_dir}")
        try:
            code = entry.fn(spec, out_dir, overrides=overrides, param_set=args.param_set,
                            t_end=args.t_end, progress=progress)
        except DiagramError as e:
            # The runner found the diagram unfit (a block or parameter it needs is missing):
            # bad input at the [run] runner line, unless the error already names a file.
            if isinstance(e, DiagramFileError):
                raise
            raise spec.context.wrap(DiagramError(
                f"the scenario runner '{entry.name}' cannot run this diagram: {e}"),
                ("run",), "runner") from None
        finally:
            if bar_holder:
                bar_holder[0].close()
        return EXIT_OK if code is None else int(code)

    model = spec.build(args.param_set, overrides)
    settings = spec.solver_settings(args.param_set, overrides)
    t_end = args.t_end if args.t_end is not None else settings.t_end
    if t_end is None:
        raise UsageError(f"{spec.source}: no end time: set [solver] t_end in the file or pass "
                         "--t-end")
    if not t_end > settings.t_start:
        raise UsageError(f"--t-end {t_end:g} must be greater than t_start "
                         f"({settings.t_start:g})")
    from blocksim.run.simulate import simulate

    kw = settings.simulate_kwargs()
    if spec.log:
        kw["log"] = spec.log
    # The folder is checked (and leftovers of killed runs removed) before anything runs; the
    # new set is written apart and swapped in whole at the end of the block, or dropped when
    # the block raises (Ctrl-C, a bug): the previous set stays as it was.
    with OutputFolder(out_dir, owned=RUN_FILES) as out:
        bar = make_bar(settings.t_start, t_end, f"{spec.name} ")
        try:
            # Non-finite values are detected and reported by the engine, with the block's
            # name; numpy's own warnings about them would only repeat that, less precisely.
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                result = simulate(model, t_end, progress=bar, **kw)
        except SimulationError as err:
            if bar:
                bar.close()
            files = _save_failure(spec, err, out, args.param_set, overrides)
            print(f"blocksim: simulation failed: {err}", file=sys.stderr)
            for f in files:
                print(f"  partial result saved to {f}", file=sys.stderr)
            return EXIT_SIM
        if bar:
            bar.close()
        summary = summary_json(spec, result, param_set=args.param_set, overrides=overrides,
                               status="ok")
        # A good run replaces the previous set whole: stale failure files are dropped.
        result.save(out.path / "result.npz")
        result.to_csv(out.path / "signals.csv")
        if result.events:  # one row per zero-crossing event: t, block, guard
            write_events_csv(out.path / "events.csv", result.events)
        json_writer(summary)(out.path / "summary.json")
    placed = [out_dir / n for n in ("result.npz", "signals.csv", "summary.json")]
    if result.events:
        placed.append(out_dir / "events.csv")
    _print_run_summary(spec, result, settings, placed)
    return EXIT_OK


def _save_failure(spec, err: SimulationError, out: OutputFolder, param_set: str | None,
                  overrides: dict[str, Any]) -> list[Path]:
    """Put the partial result next to (never over) the files of a good earlier run.

    The previous set is kept whole (a previous failure's files excepted) and ``failed.npz``
    and ``failed.json`` are added; the new set replaces the folder when ``out`` commits.
    """
    result = err.result
    if result is None:
        out.discard()  # nothing to add: the folder stays as it was
        return []
    out.carry_all(exclude=FAILURE_FILES)
    result.save(out.path / "failed.npz")
    json_writer(summary_json(spec, result, param_set=param_set, overrides=overrides,
                             status="failed", error=err))(out.path / "failed.json")
    return [out.target / n for n in FAILURE_FILES]


def _print_run_summary(spec, result, settings, placed: list[Path]) -> None:
    m = result.meta
    print(f"{spec.name}: ok, t = {result.t[0]:g} .. {result.t[-1]:g} s, {settings.describe()}, "
          f"{len(result.t)} samples of {len(result.signals)} signals, "
          f"wall {m.get('wall_time', 0.0):.3g} s, {m.get('n_rhs', 0)} rhs evaluations")
    shown = result.signals[:8]
    for name in shown:
        v = np.asarray(result[name][-1], dtype=float).reshape(-1)
        val = f"{v[0]:.6g}" if v.size == 1 else "[" + ", ".join(f"{x:.4g}" for x in v[:6]) + (
            ", ...]" if v.size > 6 else "]")
        print(f"  {name} = {val} at t = {result.t[-1]:g} s")
    if len(result.signals) > len(shown):
        print(f"  ... and {len(result.signals) - len(shown)} more signals")
    print(f"  {_describe_path(m.get('fast_path', {}))}")
    print("  wrote " + ", ".join(str(p) for p in placed))


def _describe_path(fp: dict[str, Any]) -> str:
    """One line on which path ran: ``fast path (compiled; cache hit, 0.12 s)`` or why not."""
    if fp.get("used"):
        how = {"hit": "loaded from the cache", "miss": "compiled and cached",
               "memory": "already loaded"}.get(fp.get("cache", ""), "compiled")
        seconds = fp.get("compile_s", 0.0) + fp.get("loop_compile_s", 0.0)
        policy = f"; {fp['policy']}" if fp.get("policy") else ""  # why "auto" compiled
        return f"fast path ({how} in {seconds:.2g} s){policy}"
    return f"plain path: {fp.get('reason', 'fast path not used')}"

