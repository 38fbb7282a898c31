"""The ``blocksim`` command line: check, run, graph, linearize and list diagram files, and
sweep robustness campaigns (:mod:`blocksim.campaign`).

Exit codes: 0 success, 2 bad input (a malformed file, unknown names, bad arguments), 1 a
simulation that failed (its partial result is saved), 130 interrupted.

The commands are in :mod:`~blocksim.cli.run`, :mod:`~blocksim.cli.check` (check, graph,
types), :mod:`~blocksim.cli.linearize` and :mod:`~blocksim.cli.sweep`; this module holds the
argument parser and :func:`main`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import traceback
from collections.abc import Callable, Sequence

from blocksim.cli.common import (
    EXIT_INPUT,
    EXIT_INTERRUPT,
    EXIT_OK,
    EXIT_SIM,
    UsageError,
    count_arg,
    float_arg,
)
from blocksim.cli.progress import PROGRESS_DELAY
from blocksim.errors import BlocksimError, DiagramError, SimulationError
from blocksim.startup import exit_now, is_command, loud_interrupts


def command(module: str, name: str) -> Callable[[argparse.Namespace], int]:
    """The command ``name`` of ``blocksim.cli.<module>``, imported when it runs.

    The commands import numpy, scipy and the engine; importing them inside :func:`main`
    means a Ctrl-C while they load is an interruption like any other (one line, exit 130).
    """
    def run(args: argparse.Namespace) -> int:
        fn = getattr(importlib.import_module(f"blocksim.cli.{module}"), name)
        return fn(args)

    run.__name__ = run.__qualname__ = name
    return run


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    from blocksim import __version__

    p = argparse.ArgumentParser(
        prog="blocksim",
        description="Check, run, draw and linearise block diagrams described in TOML files "
                    "(format: docs/diagram-format.md).",
        epilog="Exit codes: 0 ok, 1 simulation failed (partial result saved), 2 bad input.")
    p.add_argument("--version", action="version", version=f"blocksim {__version__}")
    p.add_argument("--traceback", action="store_true",
                   help="show Python tracebacks for errors (for debugging blocksim itself)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("file", metavar="FILE", help="diagram file (.toml)")
        sp.add_argument("--set", action="append", metavar="NAME=VALUE", default=[],
                        help="override a [parameters] value (Kp=2.5), a block parameter "
                             "(kp.k=2) or a subsystem's parameter (ctrl.Kp=1); VALUE is a TOML "
                             "value: 2, 1e-3, [1, 2], \"text\", true. Repeatable")
        sp.add_argument("--param-set", metavar="NAME",
                        help="apply [parameter_sets.NAME] over [parameters]")
        allow_path(sp)

    def allow_path(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--allow-path", action="append", metavar="DIR", default=[],
                        help="also read files from DIR: subsystem files, a campaign's "
                             "diagram (by default every file a diagram or campaign names must "
                             "lie in its own folder, symbolic links resolved). Repeatable")

    sp = sub.add_parser("check", help="validate a diagram file (load and build)",
                        description="Load and build FILE; print a one-line summary, or the "
                                    "first mistake with its file, table and line (exit 2).")
    common(sp)
    sp.set_defaults(func=command("check", "cmd_check"))

    sp = sub.add_parser("run", help="simulate a diagram file and save the results",
                        description="Simulate FILE with its [solver] settings and write "
                                    "result.npz, signals.csv and summary.json to DIR. A file "
                                    "with a [run] runner hands the run to that registered "
                                    "scenario runner instead.")
    common(sp)
    sp.add_argument("--out", metavar="DIR", help="output directory (default out/<diagram name>)")
    sp.add_argument("--t-end", type=float_arg, metavar="T", help="end time [s] (default: the "
                                                              "file's [solver] t_end)")
    sp.add_argument("--solver", metavar="METHOD", help="solver method: rk4, euler, RK45, RK23, "
                                                       "DOP853, Radau, BDF, LSODA")
    sp.add_argument("--dt", type=float_arg, metavar="DT", help="fixed step [s] for rk4/euler")
    sp.add_argument("--log-dt", type=float_arg, metavar="DT", help="interval of logged samples [s]")
    sp.add_argument("--max-rhs", type=count_arg, metavar="N",
                    help="adaptive solvers: the most right-hand-side evaluations of the run "
                         "(default: the file's [solver] max_rhs, else 10^6); past it the run "
                         "stops as failed (exit 1), its samples kept")
    sp.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                    help="progress bar on stderr: auto = on a terminal, for runs longer than "
                         f"{PROGRESS_DELAY:g} s (default auto)")
    sp.add_argument("--no-runner", action="store_true",
                    help="ignore the file's [run] runner and do a single simulation")
    sp.add_argument("--fast", action=argparse.BooleanOptionalAction, default=None,
                    help="--fast: require the compiled fast path (numba; error if a block "
                         "cannot be compiled); --no-fast: the plain Python path. Default: "
                         "the fast path when numba is installed and every block compiles "
                         "($BLOCKSIM_FAST=0/1 changes the default)")
    sp.set_defaults(func=command("run", "cmd_run"))

    sp = sub.add_parser("graph", help="draw a diagram (PNG, SVG, PDF or DOT)",
                        description="Draw FILE from the built model: blocks with their ports, "
                                    "wires, subsystems as clusters. PNG/SVG/PDF are drawn with "
                                    "matplotlib (no Graphviz needed); .dot writes Graphviz text.")
    common(sp)
    sp.add_argument("-o", "--output", metavar="PATH",
                    help="output file: .png, .svg, .pdf or .dot (default "
                         "out/<diagram name>/diagram.png)")
    sp.add_argument("--depth", type=int, metavar="N",
                    help="expand subsystems N levels deep (0: every subsystem one box); "
                         "default all")
    sp.add_argument("--engine", choices=("matplotlib", "dot"), default="matplotlib",
                    help="renderer for PNG/SVG/PDF (dot needs Graphviz on PATH)")
    sp.set_defaults(func=command("check", "cmd_graph"))

    sp = sub.add_parser("linearize", help="linearise at an operating point; print A, B, C, D "
                                          "and poles",
                        description="Linearise FILE at an operating point and print the "
                                    "state-space matrices and the poles with damping and "
                                    "natural frequency.")
    common(sp)
    sp.add_argument("--inputs", nargs="+", metavar="NAME", default=[],
                    help="inputs: exposed inputs or block input ports (plant.u, plant.u[1]); "
                         "an input port is perturbed additively")
    sp.add_argument("--outputs", nargs="+", metavar="NAME", default=[],
                    help="outputs: signals (plant.y, plant.x[4], ctrl.u)")
    sp.add_argument("--at", metavar="POINT", default="initial",
                    help="operating point: 'initial' (the model's initial state, default), "
                         "'t=SECONDS' (simulate to that time with the file's solver settings) "
                         "or 'result.npz[:SECONDS]' (a saved result's state, last sample or "
                         "nearest SECONDS)")
    sp.add_argument("--save", metavar="OUT.npz", help="also save A, B, C, D, poles and names")
    sp.add_argument("--loop", nargs="+", metavar="SIGNAL", default=[],
                    help="print the loop transfer L broken at each SIGNAL, one at a time "
                         "(convention: the loop is u = -L u)")
    sp.add_argument("--open", nargs="+", metavar="SIGNAL", default=[],
                    help="open these signals or input ports (for every --loop, and for "
                         "--inputs/--outputs)")
    sp.add_argument("--margins", action="store_true",
                    help="with --loop: gain, phase, delay and disk margins with crossovers")
    sp.add_argument("--bode", metavar="OUT.png", help="with --loop: save a Bode plot")
    sp.add_argument("--nyquist", metavar="OUT.png", help="with --loop: save a Nyquist plot")
    sp.set_defaults(func=command("linearize", "cmd_linearize"))

    sp = sub.add_parser("types", help="list the registered block types and runners",
                        description="List block types (built-in and from plugins) with their "
                                    "parameters, and registered scenario runners.")
    sp.add_argument("names", nargs="*", metavar="TYPE", help="describe these types in detail")
    sp.add_argument("--doc", action="append", metavar="NAME", default=[],
                    help="print the catalogue entry of block type NAME (Markdown: maths, "
                         "ports with units, parameters; docs/blocks.md holds them all)")
    sp.set_defaults(func=command("check", "cmd_types"))

    sp = sub.add_parser("sweep", help="run a robustness campaign (many runs, in chunks; "
                                      "resumable)",
                        description="Run the campaign CAMPAIGN (format: "
                                    "docs/campaign-format.md): every case's run, metrics and "
                                    "criteria, in chunks written to DIR as they finish; run "
                                    "the same command again to resume after an interruption. "
                                    "Ends with summary.json, plots/ and a printed summary.",
                        epilog="Exit codes: 0 every case met every criterion, 1 some case "
                               "failed a criterion or raised, 2 bad campaign file or "
                               "arguments, 3 workers or scheduler failed, 130 interrupted "
                               "(after 3 and 130 the same command resumes).")
    sp.add_argument("campaign", metavar="CAMPAIGN", help="campaign file (.toml)")
    sp.add_argument("--out", metavar="DIR", help="output directory (default out/<campaign "
                                                 "name>)")
    sp.add_argument("--workers", type=int, metavar="N",
                    help="worker processes (default: the number of CPUs; 0: run in this "
                         "process); with --scheduler local, the LocalCluster's size")
    sp.add_argument("--scheduler", metavar="ADDRESS",
                    help="run the chunks on a Dask cluster: a scheduler address "
                         "(tcp://host:8786), or 'local' for an embedded LocalCluster (needs "
                         "pip install 'blocksim[dask]')")
    sp.add_argument("--chunk-size", type=int, metavar="N",
                    help="cases per chunk (default: the campaign file's, else 8); an existing "
                         "output folder must be resumed with its own chunk size")
    sp.add_argument("--limit", type=int, metavar="N",
                    help="run only the first N cases (a later run without --limit goes on "
                         "from there)")
    sp.add_argument("--restart", action="store_true",
                    help="discard the results already in DIR (also those of another or a "
                         "changed campaign)")
    sp.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                    help="progress bar with runs/s on stderr (auto: on a terminal)")
    sp.add_argument("--no-plots", action="store_true", help="write no plots")
    allow_path(sp)
    sp.add_argument("--fast", action=argparse.BooleanOptionalAction, default=None,
                    help="--fast: require the compiled fast path in every run; --no-fast: the "
                         "plain Python path. Default: the fast path when numba is installed "
                         "and every block compiles (set in the workers' environment as "
                         "BLOCKSIM_FAST)")
    sp.set_defaults(func=command("sweep", "cmd_sweep"))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``blocksim`` console script; returns the exit code.

    A Ctrl-C at any point, while the command's modules load too, prints one line and
    returns :data:`EXIT_INTERRUPT` (130), without a traceback.

    As the program itself (the console script or ``python -m blocksim``, reading
    ``sys.argv``) it ends the process with that code instead of returning
    (:func:`blocksim.startup.exit_now`: streams flushed, :mod:`atexit` handlers run, the
    interpreter's second-long teardown of the loaded compiled modules skipped).
    """
    code = run_command(argv)
    if argv is None and is_command():
        exit_now(code)
    return code


def run_command(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command; its exit code."""
    args: argparse.Namespace | None = None
    try:
        loud_interrupts()  # the start-up hook's work is done: Ctrl-C is handled here now
        args = build_parser().parse_args(argv)
        return args.func(args)
    except KeyboardInterrupt:
        return interrupted()
    except BrokenPipeError:
        # Output piped into `head` and the like: stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except SimulationError as e:
        return failed(args, f"simulation failed: {e}", EXIT_SIM)
    except (DiagramError, UsageError, BlocksimError, OSError) as e:
        return failed(args, f"error: {e}", EXIT_INPUT)


def interrupted() -> int:
    """Say so in one line (a second Ctrl-C meanwhile is ignored) and return 130."""
    main_thread = threading_is_main()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        print("\nblocksim: interrupted", file=sys.stderr)
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    return EXIT_INTERRUPT


def failed(args: argparse.Namespace | None, message: str, code: int) -> int:
    """Print ``message`` (and the traceback with ``--traceback``); return ``code``."""
    try:
        if args is not None and args.traceback:
            traceback.print_exc()
        print(f"blocksim: {message}", file=sys.stderr)
    except KeyboardInterrupt:
        return interrupted()
    return code


def threading_is_main() -> bool:
    """Whether this is the main thread (the only one that may set signal handlers)."""
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
