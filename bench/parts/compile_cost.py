"""The cold compile time of the fast path against the plan's size: the calibration of the
compile-time estimate of :mod:`blocksim.run.fastpolicy` (``COMPILE_LOOP_S``,
``COMPILE_PER_CALL_S``, ``COMPILE_PER_KB_S``).

``python -m bench.parts.compile_cost`` (from the repository root) compiles the fast path of a
few shipped diagrams and a generated chain, each in a fresh interpreter with empty compile
caches (``BLOCKSIM_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` in a new temporary folder), and times
what ``fast=True`` waits for before a run starts: the generated module (right-hand side,
outputs) and the integration loop of the solver. It prints one line per case (loop, kernel
calls, kB of kernel bytecode, CPU seconds, the policy's estimate, wall seconds), the
non-negative least-squares fit of ``CPU seconds = loop + per_call * calls + per_kb * kB`` and
the machine's load; ``--json`` prints it all as JSON instead. CPU time of the process,
because the policy compares it with the plain run's CPU time (a loaded machine slows both
alike); a loop that the build compiles ahead in a worker process runs beside it and is not
counted. About 5 minutes on 2 cores when quiet.

The policy's constants are that fit, rounded; after a change to the compiled path's code
generation, run this again and update them (with the machine and load) if they moved.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: (diagram file or ``chainN``, solver): small to large plans, the three loop kinds.
CASES = (
    ("diagrams/examples/bicycle.toml", "rk4"),
    ("diagrams/example_servo.toml", "rk4"),
    ("diagrams/bench/td_ndo_loop.toml", "rk4"),
    ("diagrams/fig2_ndo.toml", "RK45"),
    ("diagrams/fig2_ndo.toml", "DOP853"),
    ("diagrams/ahv_plant.toml", "RK45"),
    ("diagrams/fig1_ahv_dsc_ndo.toml", "RK45"),
    ("chain100", "rk4"),
)
LOOPS = ("fixed", "rk45", "scipy")


def worker(target: str, solver: str) -> None:
    """In a fresh interpreter: build ``target``'s model, then time its compiled module and
    loop (``choose_path(model, True, solver)``); one JSON line on stdout."""
    from blocksim.run import fastpolicy
    from blocksim.run.paths import choose_path

    if target.startswith("chain"):
        from bench.parts.scaling import chain_toml
        from blocksim.files import DiagramFile

        model = DiagramFile.parse(chain_toml(int(target[5:])), source=target).build()
    else:
        from blocksim.files import load_diagram

        model = load_diagram(ROOT / target).build()
    import numba  # noqa: F401  (imported before the clock starts: every path imports it)

    t0, c0 = time.perf_counter(), time.process_time()
    plan, info = choose_path(model, True, solver)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    calls = len(model.plan.output_steps) + len(model.plan.derivative_steps)
    print(json.dumps({"case": target, "solver": solver, "calls": calls,
                      "loop": fastpolicy.loop_kind(model.plan, solver),
                      "kb": fastpolicy.kernel_code_size(model.plan) / 1000.0,
                      "lines": plan.source.count("\n") + 1, "compile_s": cpu,
                      "wall_s": seconds,
                      "estimate_s": fastpolicy.estimate_compile_s(model.plan, solver),
                      "cache": info.get("cache")}))


def measure(target: str, solver: str) -> dict:
    """One case in a subprocess with empty caches."""
    with tempfile.TemporaryDirectory(prefix="blocksim-compile-cost-") as tmp:
        env = dict(os.environ, BLOCKSIM_CACHE_DIR=str(Path(tmp) / "bs"),
                   NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        out = subprocess.run([sys.executable, "-m", "bench.parts.compile_cost", "--worker",
                              target, solver], cwd=ROOT, env=env, capture_output=True,
                             text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def fit(rows: list[dict]) -> dict[str, float]:
    """The non-negative least-squares constants: one per loop kind, per call, per kB."""
    import numpy as np
    from scipy.optimize import nnls

    a = np.array([[float(r["loop"] == k) for k in LOOPS] + [r["calls"], r["kb"]]
                  for r in rows])
    coef, _ = nnls(a, np.array([r["compile_s"] for r in rows]))
    return {**{f"loop_{k}": float(c) for k, c in zip(LOOPS, coef[:3], strict=True)},
            "per_call": float(coef[3]), "per_kb": float(coef[4])}


def main(argv: list[str]) -> None:
    if argv[:1] == ["--worker"]:
        worker(argv[1], argv[2])
        return
    rows = []
    for target, solver in CASES:
        row = measure(target, solver)
        rows.append(row)
        if "--json" not in argv:
            print(f"{target:34s} {solver:6s} {row['loop']:5s} {row['calls']:4d} calls "
                  f"{row['kb']:6.1f} kB {row['compile_s']:7.2f} s CPU (estimate "
                  f"{row['estimate_s']:.1f} s) {row['wall_s']:7.2f} s wall", flush=True)
    coef = fit(rows)
    load = os.getloadavg()
    if "--json" in argv:
        print(json.dumps({"cases": rows, "fit": coef, "load": load}))
    else:
        print("fit: " + ", ".join(f"{k} {v:.3g}" for k, v in coef.items())
              + f"   (load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}, {os.cpu_count()} cores)")


if __name__ == "__main__":
    main(sys.argv[1:])
