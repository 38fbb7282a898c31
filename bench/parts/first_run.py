"""The main job's first run, by phase: import, load, build, compile, simulate, write.

``python -m bench.parts.first_run`` (from the repository root) runs the main job
(``diagrams/fig1_ahv_dsc_ndo.toml``, its three Lambda runs, CSV, npz, figures) in fresh
interpreters, first with empty compile caches (``BLOCKSIM_CACHE_DIR`` and
``NUMBA_CACHE_DIR`` pointing to new temporary folders: what a first run after installing
sees), then again with the caches that run filled (warm), and prints both runs' phases:

- ``import``: ``blocksim``, its command line and the AHV package;
- ``load``: reading and checking the diagram file;
- ``build``: the model (flatten, schedule, plan, code generation of the plain path);
- ``compile``: the compiled fast path (numba: the generated module and the RK45 loop), from
  the disk cache when warm;
- ``simulate``: the three runs (``ahv_blocks.scenario.PHASES["simulations"]``);
- ``write``: the rest of :func:`ahv_blocks.scenario.run_scenario`: metrics, the waits for the
  background writer (npz, CSV) and the figure workers, ``summary.json``;
- ``total``: the interpreter's wall time from outside (start-up included);
- ``cpu``: the CPU time (user + system) of the command and its worker processes.

Also callable as :func:`part_first_run` (JSON-ready dictionary).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
AHV_TOML = ROOT / "diagrams" / "fig1_ahv_dsc_ndo.toml"

#: Run in a fresh interpreter: the main job's steps one by one, their times as JSON.
SCRIPT = """
import json, sys, time
t0 = time.perf_counter()
import blocksim as bs
from blocksim.files import DiagramFile
from ahv_blocks import scenario
t1 = time.perf_counter()
spec = DiagramFile.read(sys.argv[2])
t2 = time.perf_counter()
model = spec.build()
settings = spec.solver_settings()
t3 = time.perf_counter()
kw = settings.simulate_kwargs()
bs.simulate(model, 1e-3, **{**kw, "log_dt": None}, fast=True)  # compiles (or loads) it all
t4 = time.perf_counter()
opts = spec.runner_options()
summary = scenario.run_scenario(model, sys.argv[3], lambdas=list(opts["lambdas"]),
                                t_end=float(settings.t_end or 300.0), solver=kw,
                                figures=opts["figures"], echo=lambda s: None)
t5 = time.perf_counter()
ph = dict(scenario.PHASES)
walls = [r.get("wall_time", 0.0) for r in summary["runs"].values()]
with open(sys.argv[1], "w") as fh:
    json.dump({"status": summary["status"], "import": t1 - t0, "load": t2 - t1,
               "build": t3 - t2, "compile": t4 - t3, "simulate": ph["simulations"],
               "write": (t5 - t4) - ph["simulations"], "in_process": t5 - t0,
               "runs_wall_time": walls, "plan": model.fast_plan().info}, fh, default=str)
from blocksim.startup import exit_now
exit_now(0)  # as the blocksim command ends: no interpreter teardown
"""

#: The issue's targets: the first run with an empty cache, the warm run, and the warm run
#: against the sum of its runs' own wall_time.
COLD_TARGET_S, WARM_TARGET_S, RATIO_TARGET = 25.0, 6.0, 2.0

PHASES = ("import", "load", "build", "compile", "simulate", "write", "total", "cpu")


def _one(env: dict[str, str], tmp: Path, tag: str) -> dict[str, Any]:
    res, out = tmp / f"{tag}.json", tmp / f"out-{tag}"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(res), str(AHV_TOML), str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    total = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0 or not res.exists():
        raise RuntimeError(f"the main job failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    got = json.loads(res.read_text())
    got["total"] = total
    # CPU seconds of the command and its workers (user + system): on a loaded machine the
    # wall times stretch, this much less
    got["cpu"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return got


def part_first_run(cache_dir: str | None = None) -> dict[str, Any]:
    """The cold run (empty caches in ``cache_dir`` or a new temporary folder), then a warm
    one on the caches it filled; phases in seconds and the machine load before each."""
    with tempfile.TemporaryDirectory(prefix="blocksim-first-run-") as tmp_s:
        tmp = Path(tmp_s)
        base = Path(cache_dir) if cache_dir else tmp / "cache"
        env = {**os.environ, "BLOCKSIM_CACHE_DIR": str(base / "blocksim"),
               "NUMBA_CACHE_DIR": str(base / "numba")}
        out: dict[str, Any] = {"status": "ok",
                               "command": f"main job of {AHV_TOML.relative_to(ROOT)}",
                               "machine_load": {}}
        for tag in ("cold", "warm"):
            out["machine_load"][tag] = [round(v, 2) for v in os.getloadavg()]
            out[tag] = _one(env, tmp, tag)
        return out


def render(d: dict[str, Any]) -> list[str]:
    """Markdown lines of a :func:`part_first_run` result."""
    lines = [f"The {d['command']} in fresh interpreters: first with empty compile caches "
             "(`BLOCKSIM_CACHE_DIR` and `NUMBA_CACHE_DIR` new folders), then warm on the "
             "caches that run filled (`python -m bench.parts.first_run`). Targets: empty cache "
             f"<= {COLD_TARGET_S:g} s, warm <= {WARM_TARGET_S:g} s and <= {RATIO_TARGET:g}x the "
             "sum of the runs' wall_time.", "",
             "| phase | empty cache (first run) | warm cache |", "|---|---|---|"]
    for ph in PHASES:
        lines.append(f"| {ph} | {d['cold'][ph]:.2f} s | {d['warm'][ph]:.2f} s |")
    for tag in ("cold", "warm"):
        walls = d[tag]["runs_wall_time"]
        lines.append("")
        lines.append(f"{tag}: load averages {d['machine_load'][tag]} before; runs' wall_time "
                     f"{', '.join(f'{w:.2f}' for w in walls)} s (sum {sum(walls):.2f} s); "
                     f"total / sum = {d[tag]['total'] / max(sum(walls), 1e-9):.2f}")
        plan = d[tag].get("plan") or {}
        if "compile_s" in plan:  # the compile phase's two parts, as the fast plan reports them
            lines.append(f"{tag} compile: module {float(plan['compile_s']):.2f} s "
                         f"({plan.get('cache')}), RK45 loop "
                         f"{float(plan.get('loop_compile_s', 0.0)):.2f} s "
                         f"({plan.get('loop_cache', '-')}: 'ahead' = compiled meanwhile by a "
                         "worker process)")
    return lines


def main() -> int:
    """Print both runs' phases."""
    d = part_first_run(sys.argv[1] if len(sys.argv) > 1 else None)
    print("\n".join(render(d)))
    return 0 if d["cold"]["status"] == 0 and d["warm"]["status"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
