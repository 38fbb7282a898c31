"""The paper's scenario (the project's main job): Figure 1 at three uncertainty levels.

``blocksim run diagrams/fig1_ahv_dsc_ndo.toml`` lands here through the ``[run]`` table of the
diagram file (runner ``ahv.main_job``). For each Lambda it simulates the loop, writes
``signals.csv`` and ``result.npz`` to ``<out>/lambda_<L>/``; then the figures (Figs. 3-19,
three curves per axis), ``summary.json`` and a printed table go to ``<out>/``.

The column table (:func:`columns`) relies on the block names of the Figure 1 diagram file:
``plant``, ``V_ref``, ``h_ref``, ``lin``, ``decouple``, ``sat``, ``truth``, ``dsc_<level>``,
``td_<level>``, ``ndo_<level>``.

The outputs stay off the critical path: the figures are drawn by worker processes
(:class:`ahv_blocks.figure_pool.FigurePool`, started before the first run, each run's lines
added as it finishes), and each run's ``result.npz`` and ``signals.csv`` are written by a
background thread (the CSV formatter is compiled and releases the GIL) while the next run
simulates.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

import blocksim as bs
from blocksim.run.fastpolicy import planned_runs
from blocksim.run.outputs import OutputFolder, safe_path_component
from blocksim.run.results import write_csv

from .disturbances import LEVELS
from .metrics import check_criteria, scenario_metrics

#: Virtual laws and their tracking-differentiator derivatives, by level.
VIRTUAL = ("v1", "v2", "h1", "h2", "h3")

#: Wall times [s] of the last :func:`run_scenario` call, by phase ("simulations", "metrics",
#: "npz", "csv", "figures", "summary"), summed over the Lambda runs: the time the calling
#: thread spent on each, so "npz" and "csv" are its waits for the background writer and
#: "figures" its wait for the figure workers after the last run (the work overlapped with
#: the simulations is not counted again). Kept out of ``summary.json`` (whose content does
#: not depend on how fast the machine is, apart from the runs' own wall times);
#: ``bench/run_all.py`` part (d) reads it.
PHASES: dict[str, float] = {}


def columns(r: bs.SimulationResult) -> dict[str, np.ndarray]:
    """The named columns of ``signals.csv`` from a Figure 1 run."""
    x = r["plant.x"]
    sat, cmd = r["sat.y"], r["decouple.U"]
    cols: dict[str, np.ndarray] = {
        "t": r.t, "V": x[:, 0], "h": x[:, 4], "V_ref": r["V_ref.y"], "h_ref": r["h_ref.y"],
        "dV_ref": r["V_ref.dy"], "dh_ref": r["h_ref.dy"],
        "alpha": x[:, 2], "gamma": x[:, 1], "q": x[:, 3], "beta": x[:, 5],
        "beta_c": sat[:, 0], "delta_e": sat[:, 1],
        "beta_c_cmd": cmd[:, 0], "delta_e_cmd": cmd[:, 1],
        "alpha_deg": np.degrees(x[:, 2]), "gamma_deg": np.degrees(x[:, 1]),
        "delta_e_deg": np.degrees(sat[:, 1]), "Mach": r["plant.mach"],
    }
    chan = np.column_stack([r["lin.v"], r["lin.h"]])
    truth = r["truth.d"]
    for i, lvl in enumerate(LEVELS):
        cols[lvl] = chan[:, i]
        cols[f"zhat_{lvl}"] = r[f"ndo_{lvl}.z_hat"]
        cols[f"dhat_{lvl}"] = r[f"ndo_{lvl}.d_hat"]
        cols[f"dtrue_{lvl}"] = truth[:, i]
        cols[f"e_{lvl}"] = r[f"dsc_{lvl}.e"]
    for lvl in VIRTUAL:
        cols[f"z_{lvl}"] = r[f"dsc_{lvl}.z"]
        cols[f"dz_{lvl}"] = r[f"td_{lvl}.x2"]
    cols["nu_v"] = r["dsc_v3.z"]
    cols["nu_h"] = r["dsc_h4.z"]
    return cols


def run_scenario(
    model: bs.CompiledModel,
    out_dir: Path,
    *,
    lambdas: Iterable[float] = (5.0, 10.0, 15.0),
    t_end: float = 300.0,
    solver: Mapping[str, Any] | None = None,
    params: Mapping[str, Any] | None = None,
    figures: bool = True,
    progress: Callable[[str, float], None] | None = None,
    echo: Callable[[str], None] = print,
) -> dict:
    """Run the scenario at each Lambda; write results, figures and the summary; return it.

    The folder's files appear together or not at all (:class:`blocksim.run.outputs.
    OutputFolder`): an interrupted call leaves the previous set as it was. A run that fails
    writes ``failed.npz`` (its partial result) and ``failed.json`` into its ``lambda_<L>/``,
    next to (never over) the previous good ``result.npz`` and ``signals.csv`` there, which
    are kept; the summary reports it. When every run fails, the previous ``summary.json`` and
    ``figures/`` are kept too and this call's summary is written to ``failed.json``.
    """
    solver = dict(solver or {})
    out_dir = Path(out_dir)
    missing = [n for n in SCENARIO_PARAMS if not _has_param(model, n)]
    if missing:  # not an AHV loop: say so before any worker starts or any file is touched
        raise bs.DiagramError(f"{model.name}: the AHV scenario needs the parameters "
                              f"{', '.join(missing)} (the blocks V_cmd, h_cmd and unc of the "
                              "AHV loop), which this diagram does not have")
    # Checked (and leftovers of killed runs removed) before anything runs.
    out = OutputFolder(out_dir, owned=SCENARIO_FILES)
    pool = None
    if figures:
        from .figure_pool import FigurePool

        pool = FigurePool()  # the workers import matplotlib while the first run simulates
    try:
        with out, ThreadPoolExecutor(max_workers=1, thread_name_prefix="ahv-writer") as io:
            return _run_into(out, model, lambdas=lambdas, t_end=t_end, solver=solver,
                             params=params, pool=pool, io=io, progress=progress, echo=echo)
    finally:
        if pool is not None:
            pool.close()


#: The parameters :func:`run_scenario` reads (the commands' final values, the switch time of
#: the uncertainty) and sets (its level Lambda).
SCENARIO_PARAMS = ("V_cmd.final", "h_cmd.final", "unc.t_on", "unc.Lambda")
def _has_param(model: bs.CompiledModel, name: str) -> bool:
    try:
        model.get_param(name)
    except bs.DiagramError:
        return False
    return True


#: What :func:`run_scenario` writes into its folder (replaced or dropped by the next call).
SCENARIO_FILES = ("lambda_*", "figures", "summary.json", "failed.json")
FAILURE_FILES = ("failed.npz", "failed.json")


def _write_run(r: bs.SimulationResult, cols: dict[str, np.ndarray], run_dir: Path
               ) -> tuple[float, float]:
    """``result.npz`` and ``signals.csv`` of one run (in the writer thread); their times."""
    t0 = time.perf_counter()
    r.save(run_dir / "result.npz")
    t1 = time.perf_counter()
    write_csv(run_dir / "signals.csv", cols)
    return t1 - t0, time.perf_counter() - t1


def _run_into(out: OutputFolder, model: bs.CompiledModel, *, lambdas: Iterable[float],
              t_end: float, solver: dict[str, Any], params: Mapping[str, Any] | None,
              pool: Any, io: ThreadPoolExecutor,
              progress: Callable[[str, float], None] | None,
              echo: Callable[[str], None]) -> dict:
    """The body of :func:`run_scenario`, writing the new set into ``out.path``; ``pool``
    (a :class:`~ahv_blocks.figure_pool.FigurePool` or None) draws the figures and ``io``
    writes each run's files."""
    stage = out.path
    V_final = float(model.get_param("V_cmd.final"))
    h_final = float(model.get_param("h_cmd.final"))
    t_switch = float(model.get_param("unc.t_on"))
    runs: dict[str, dict[str, np.ndarray]] = {}
    summary: dict[str, Any] = {"diagram": model.name, "source": model.source, "t_end": t_end,
                               "solver": solver, "runs": {}}
    wall0 = time.perf_counter()
    status = 0
    PHASES.clear()
    phases = dict.fromkeys(("simulations", "metrics", "npz", "csv", "figures", "summary"), 0.0)
    clock = [time.perf_counter()]

    def lap(phase: str) -> None:
        now = time.perf_counter()
        phases[phase] += now - clock[0]
        clock[0] = now

    writes: list[Future] = []

    lambdas = list(lambdas)
    for k, lam in enumerate(lambdas):
        label = f"Lambda={lam:g}%"
        name = safe_path_component(f"lambda_{lam:g}", "[run] lambdas")
        run_dir = stage / name
        run_params = {**(params or {}), "unc.Lambda": lam}
        cb = (lambda t, _l=label: progress(_l, t)) if progress else None
        try:
            # The runs still to come count when "auto" weighs plain runs against a compile.
            with planned_runs(len(lambdas) - k):
                r = bs.simulate(model, t_end, params=run_params, progress=cb, **solver)
        except bs.SimulationError as err:
            lap("simulations")
            status = 1
            # Next to, never over, the previous good result of this Lambda.
            kept = out.carry(name, exclude=FAILURE_FILES)
            run_dir.mkdir(exist_ok=True)
            if err.result is not None:
                err.result.save(run_dir / "failed.npz")
            (run_dir / "failed.json").write_text(json.dumps(_clean({
                "run": label, "status": "failed", "error": str(err), "time": err.time,
                "block": err.block, "port": err.port,
                "samples": 0 if err.result is None else len(err.result.t)}), indent=2))
            lap("npz")
            summary["runs"][label] = {"status": "failed", "error": str(err),
                                      "previous_result_kept": kept}
            echo(f"{label}: FAILED: {err}")
            continue
        lap("simulations")
        cols = columns(r)
        runs[label] = cols
        m = scenario_metrics(cols, t_switch=t_switch)
        m["wall_time"] = r.meta["wall_time"]
        m["n_rhs"] = r.meta["n_rhs"]
        m["criteria"] = check_criteria(m, cols, V_final=V_final, h_final=h_final,
                                       t_switch=t_switch)
        summary["runs"][label] = {"status": "ok", **m}
        if pool is not None:
            pool.add(label, cols)
        lap("metrics")
        writes.append(io.submit(_write_run, r, cols, run_dir))
        del r
    for w in writes:  # the last run's files (the others were written meanwhile)
        w.result()
    lap("csv")
    summary["wall_time_total"] = time.perf_counter() - wall0
    if pool is not None and runs:
        summary["figures"] = [p.name for p in pool.finish(stage / "figures")]
        lap("figures")
    if runs:
        (stage / "summary.json").write_text(json.dumps(_clean(summary), indent=2))
    else:
        # Every run failed: the previous summary and figures stay with the results kept,
        # and this call's summary goes next to them.
        summary["previous_result_kept"] = out.carry("summary.json")
        out.carry("figures")
        (stage / "failed.json").write_text(json.dumps(_clean(summary), indent=2))
    echo(format_table(summary))
    lap("summary")
    PHASES.update(phases)
    return {"status": status, **summary}


def format_table(summary: Mapping[str, Any]) -> str:
    """The printed table of a summary."""
    ok_runs = {k: v for k, v in summary["runs"].items() if v.get("status") == "ok"}
    if not ok_runs:
        return "no successful run"
    labels = list(ok_runs)
    rows: list[tuple[str, list[str]]] = []

    def row(name: str, fn: Callable[[dict], str]) -> None:
        rows.append((name, [fn(ok_runs[k]) for k in labels]))

    row("max |V-V_ref| before 150 s [m/s]", lambda m: _num(m["max_abs_eV_before"], ".4f"))
    row("max |V-V_ref| after 150 s [m/s]", lambda m: _num(m["max_abs_eV_after"], ".4f"))
    row("max |h-h_ref| before 150 s [m]", lambda m: _num(m["max_abs_eh_before"], ".4f"))
    row("max |h-h_ref| after 150 s [m]", lambda m: _num(m["max_abs_eh_after"], ".4f"))
    first = ok_runs[labels[0]]
    row(f"recovery of V (|e| < {first['recovery_tolerance_V']:g} m/s) [s]",
        lambda m: _num(m["recovery_time_V"], ".2f"))
    row(f"recovery of h (|e| < {first['recovery_tolerance_h']:g} m) [s]",
        lambda m: _num(m["recovery_time_h"], ".2f"))
    row("V(t_end) [m/s]", lambda m: f"{m['V_end']:.4f}")
    row("h(t_end) [m]", lambda m: f"{m['h_end']:.4f}")
    row("beta_c range", lambda m: f"{m['beta_c_min']:.4f}..{m['beta_c_max']:.4f}")
    row("delta_e range [rad]", lambda m: f"{m['delta_e_min']:.4f}..{m['delta_e_max']:.4f}")
    row("saturation hit", lambda m: "yes" if (m["beta_c_saturated"] or m["delta_e_saturated"])
        else "no")
    for lvl in LEVELS:
        row(f"NDO {lvl}: RMS err / RMS d", lambda m, _l=lvl: (
            f"{m['ndo'][_l]['rms_error']:.2e}/{m['ndo'][_l]['rms_disturbance']:.2e}"
            f" ({100 * m['ndo'][_l]['ratio']:.2f}%)" if math.isfinite(m["ndo"][_l]["ratio"])
            else "n/a"))
    row("wall time [s]", lambda m: f"{m['wall_time']:.1f}")
    crit = {}
    for k in labels:
        for name, ok in ok_runs[k]["criteria"].items():
            crit.setdefault(name, []).append("n/a" if ok is None else "pass" if ok else "FAIL")
    rows += [(f"criterion: {n}", v) for n, v in crit.items()]
    w0 = max(len(r[0]) for r in rows)
    ws = [max(len(labels[j]), *(len(r[1][j]) for r in rows)) for j in range(len(labels))]
    lines = [" | ".join([" " * w0, *(lab.ljust(w) for lab, w in zip(labels, ws, strict=True))])]
    lines.append("-+-".join(["-" * w0, *("-" * w for w in ws)]))
    for name, vals in rows:
        lines.append(" | ".join([name.ljust(w0), *(v.ljust(w) for v, w in
                                                   zip(vals, ws, strict=True))]))
    return "\n".join(lines)


def _num(v: float, fmt: str) -> str:
    return format(v, fmt) if math.isfinite(v) else "n/a"


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def run_main_job(spec: Any, out_dir: Any, *, overrides: Mapping[str, Any],
                 param_set: str | None, t_end: float | None,
                 progress: Callable[[float], None] | None) -> int:
    """The ``ahv.main_job`` runner: the paper's scenario at every Lambda of ``[run] lambdas``.

    ``[run]`` options: ``lambdas`` (percent, default ``[5, 10, 15]``) and ``figures``
    (default true). The solver settings and horizon are the file's ``[solver]`` table (or
    ``--t-end``). Returns 0 when every run finished, 1 when one failed.
    """
    # Checked against the runner's declared options (ahv_blocks.registry.MAIN_JOB_OPTIONS).
    opts = spec.runner_options()
    lambdas = list(opts["lambdas"])
    model = spec.build(param_set, overrides)
    settings = spec.solver_settings(param_set, overrides)
    horizon = float(t_end if t_end is not None else (settings.t_end or 300.0))
    settings.replace(t_end=horizon).check()  # the horizon's steps and samples, before any run
    bar = (lambda label, t: progress(t)) if progress else None
    summary = run_scenario(model, Path(out_dir), lambdas=lambdas, t_end=horizon,
                           solver=settings.simulate_kwargs(), figures=opts["figures"],
                           progress=bar)
    return int(summary["status"])
