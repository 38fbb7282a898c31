"""Part (d) of the suite: where the main job's time goes (the whole ``blocksim run`` command
by phase, in fresh interpreters) and a cProfile of one plain-path run."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import blocksim as bs
from bench.parts.common import AHV_TOML, FAST, PLAIN, ROOT, fast_kwargs_supported, log, machine_load
from blocksim.files import DiagramFile

#: Run in a fresh interpreter by :func:`main_job_phases`: the ``blocksim run`` command in
#: process, its phase times (``ahv_blocks.scenario.PHASES``) and its wall time as JSON; it
#: ends as the command does (:func:`blocksim.startup.exit_now`: no interpreter teardown).
PHASE_SCRIPT = """
import json, sys, time
t0 = time.perf_counter()
from blocksim.cli import main
t1 = time.perf_counter()
rc = main(sys.argv[2:])
t2 = time.perf_counter()
from ahv_blocks import scenario
with open(sys.argv[1], "w") as fh:
    json.dump({"rc": rc, "import_s": t1 - t0, "command_s": t2 - t1,
               "phases": dict(scenario.PHASES)}, fh)
from blocksim.startup import exit_now
exit_now(rc)
"""

#: Phases of the main job, in the order of the table (``startup`` is the rest: interpreter,
#: imports, reading the file, building the model; loading the compiled plan happens in the
#: first simulation).
MAIN_JOB_PHASES = ("startup", "simulations", "metrics", "npz", "csv", "figures", "summary")


def main_job_phases(t_end: float | None, runs: int = 3) -> dict[str, Any]:
    """The whole main-job command, ``runs`` times in fresh interpreters: wall time per phase
    (median over the runs), the runs themselves, and the sizes of the files written."""
    import tempfile

    spec = DiagramFile.read(AHV_TOML)
    model = spec.build()
    fast_ok, why = fast_kwargs_supported(model)
    if fast_ok:  # compile (or load) every compiled loop the command uses, outside the timing
        bs.simulate(model, 1e-3, **{**spec.solver_settings().simulate_kwargs(),
                                    "log_dt": None}, **FAST)
    flag = "--fast" if fast_ok else "--no-fast"
    log(f"(d) the main-job command ({flag}{'' if t_end is None else f', 0..{t_end:g} s'}), "
        f"{runs} runs ...")
    samples: list[dict[str, float]] = []
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="blocksim-mainjob-") as tmp:
        for i in range(runs):
            out, res = Path(tmp) / f"out{i}", Path(tmp) / f"phases{i}.json"
            cmd = [sys.executable, "-c", PHASE_SCRIPT, str(res), "run", str(AHV_TOML), flag,
                   "--out", str(out)] + ([] if t_end is None else ["--t-end", f"{t_end:g}"])
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t0
            if proc.returncode != 0 or not res.exists():
                raise RuntimeError(f"main job failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
            got = json.loads(res.read_text())
            ph = {k: float(v) for k, v in got["phases"].items()}
            ph["startup"] = wall - sum(ph.values())
            # the issue's yardstick: the whole command against the sum of its runs' own
            # wall_time in summary.json (the same run, so the machine's load cancels)
            summary = json.loads((out / "summary.json").read_text())
            runs_wall = sum(float(r.get("wall_time", 0.0)) for r in summary["runs"].values())
            samples.append({"total": wall, **ph, "runs_wall_time": runs_wall,
                            "total_over_runs": wall / runs_wall if runs_wall > 0 else None})
            log(f"  run {i + 1}: {wall:.1f} s (" + ", ".join(
                f"{k} {ph.get(k, 0.0):.2f}" for k in MAIN_JOB_PHASES) + f"; runs' wall_time "
                f"{runs_wall:.2f} s, total / that {wall / max(runs_wall, 1e-9):.2f})")
            if i == 0:
                for f in sorted(out.rglob("*")):
                    if f.is_file():
                        key = f.suffix.lstrip(".") or f.name
                        sizes[key] = sizes.get(key, 0) + f.stat().st_size
    return {"status": "ok", "command": f"blocksim run {AHV_TOML.relative_to(ROOT)} {flag}",
            "fast": fast_ok, "fast_note": why, "t_end": t_end, "runs": samples,
            "median_s": {k: statistics.median(v.get(k, 0.0) for v in samples)
                         for k in ("total", *MAIN_JOB_PHASES, "runs_wall_time")},
            "median_total_over_runs": statistics.median(
                v["total_over_runs"] for v in samples if v["total_over_runs"] is not None),
            "bytes_by_type": sizes}


def part_profile(t_end: float, lam: float = 15.0, top: int = 15,
                 job_t_end: float | None = None, job_runs: int = 3) -> dict[str, Any]:
    """Part (d): the main-job command by phase (:func:`main_job_phases`, ``job_t_end`` None:
    the file's horizon), then cProfile of one plain-path run of it (file settings, ``t_end``
    seconds): the functions with the most own time, and own time summed per source file."""
    import cProfile
    import pstats

    out: dict[str, Any] = {"load_before": machine_load()}
    try:
        out["main_job"] = main_job_phases(job_t_end, job_runs)
    except Exception:  # noqa: BLE001 - the profile below is still worth having
        out["main_job"] = {"status": "failed", "error": traceback.format_exc()}
        log(f"  main-job phases FAILED:\n{out['main_job']['error']}")
    log(f"(d) profile of the AHV main job, plain path, 0..{t_end:g} s ...")
    spec = DiagramFile.read(AHV_TOML)
    model = spec.build()
    kw = spec.solver_settings().simulate_kwargs()
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    r = bs.simulate(model, t_end, params={"unc.Lambda": lam}, **kw, **PLAIN)
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    rows, per_file = [], {}
    total = 0.0
    for (file, line, func), (_cc, ncalls, tottime, cumtime, _callers) in stats.stats.items():
        total += tottime
        short = _short_path(file)
        per_file[short] = per_file.get(short, 0.0) + tottime
        rows.append({"function": f"{func} ({short}:{line})", "ncalls": ncalls,
                     "tottime_s": tottime, "cumtime_s": cumtime})
    rows.sort(key=lambda v: -v["tottime_s"])
    files = sorted(({"file": k, "tottime_s": v} for k, v in per_file.items()),
                   key=lambda v: -v["tottime_s"])
    return {**out, "t_end": t_end, "lambda": lam, "wall_s_profiled": wall,
            "n_rhs": r.meta["n_rhs"], "profiled_total_s": total, "top_functions": rows[:top],
            "files": files[:top], "load_after": machine_load()}


def _short_path(file: str) -> str:
    """A source path relative to the repository or site-packages, for the profile tables."""
    if file == "~":  # how pstats names C functions
        return "(built-in functions)"
    for base in (str(ROOT) + os.sep, "site-packages" + os.sep):
        if base in file:
            return file.split(base, 1)[1]
    return file

