"""The blocksim benchmark suite: one command, one session, ratios computed within one run.

Run from the repository root with blocksim's environment::

    python bench/run_all.py                  # everything (about an hour on 2 cores)
    python bench/run_all.py --quick          # short horizons: a smoke test (about 3 min;
                                             # writes bench/_out/quick/, not RESULTS.md)
    python bench/run_all.py --skip-peers     # blocksim and the floors only
    python bench/run_all.py --report-only    # RESULTS.md again from bench/_out/*.json
    python bench/run_all.py --only tdndo     # one part (tdndo, ahv, scaling, profile, batch,
                                             # ahvfloor, check, firstrun)
                                             # or entry (blocksim, floors, pathsim, bdsim,
                                             # control, simupy)

It writes ``bench/_out/<part>.json`` and ``bench/RESULTS.md`` (tables, machine, versions).
The peers run in their own virtual environments, created on first use (``bench/envs.py``),
each in a subprocess that times itself and prints JSON.

Parts:

(a) ``tdndo`` — the td-ndo loop of ``bench/td-ndo-loop.md`` (8 states, 300 s): blocksim
    from ``diagrams/bench/td_ndo_loop.toml`` (plain path, and the fast path when
    ``blocksim.simulate`` accepts ``fast=True``), PathSim, bdsim, python-control, SimuPy, a
    hand-fused Python RHS in a plain RK4 loop, the same RHS and loop compiled with numba, and
    ``solve_ivp`` on the fused Python and numba RHS. RK4 at dt = 1e-3 and an adaptive RK45-class
    solver at rtol 1e-6 / atol 1e-8. Accuracy is max |y1 - y1_ref| against ``solve_ivp``
    DOP853 at rtol 1e-10 / atol 1e-12 on the fused RHS. Medians of 5 runs, or 1 run for an
    entry whose first run took longer than 60 s.
(b) ``ahv`` — the main job (``diagrams/fig1_ahv_dsc_ndo.toml``, three Lambda runs with the
    file's RK45 settings), plain and fast path; for Lambda = 15 % also RK4 at dt = 2e-3 and
    1e-3 against an RK4 dt = 1e-4 reference (fast path when available): do the tracking errors
    max |V - V_ref| and max |h - h_ref| agree to 1 %?
(c) ``scaling`` — µs per RHS evaluation and build time of chain diagrams of 10, 100 and 1000
    blocks, and wall time of the td-ndo loop over horizons of 10, 100 and 1000 s.
(d) ``profile`` — where the main job's time goes: the whole command
    ``blocksim run diagrams/fig1_ahv_dsc_ndo.toml`` (fast path when available, warm cache) in
    a subprocess, 3 times, split into phases (start-up and model build, simulations, metrics,
    npz, CSV, figures, summary); then cProfile of 30 s of one Lambda run on the plain path
    (functions with the most own time, and own time per source file).
(e) ``batch`` — runs/s of the Figure 1 loop in batches of 1, 10, 100 and 1000 variants
    (``bench/batch_bench.py``: ``blocksim.run.batch.simulate_batch``, RK4 dt = 2e-3, a 20 s
    horizon), on the batched plain path and on the compiled path.
(f) ``ahvfloor`` — the Figure 1 loop's floor (``bench/ahv_floor.py``): the whole closed loop
    hand-fused into one numba right-hand side, against blocksim's compiled loop in the same
    process: µs per RHS evaluation (both called from one compiled loop at states of a
    blocksim run), the 300 s run with the file's RK45 settings (the floor on the same compiled
    RK45 loop and driver), the ratio compiled / floor, and the agreement of the right-hand
    sides and of the runs' end states.
(g) ``check`` — ``blocksim check`` of the 2,000-block chain of part (c) in a fresh subprocess,
    against the requirement of under 5 s wall (``bench/parts/check_time.py``), with chains of
    500 to 4,000 blocks for the growth and a three-block diagram for start-up and imports.
(h) ``firstrun`` — the main job's first run with empty compile caches, then warm, in fresh
    interpreters, by phase (import, load, build, compile, simulate, write; the total and the
    CPU time): ``bench/parts/first_run.py``, also ``python -m bench.parts.first_run``.
(i) ``stiff`` — Radau on Van der Pol at mu = 1000 (rtol 1e-9), blocksim's compiled path with
    the diagram's Jacobian against ``solve_ivp`` with an analytic Jacobian on a fused numba RHS
    (``bench/parts/stiff.py``, also ``python -m bench.parts.stiff``).
(j) ``tworate`` — sample hits on the compiled RK4 path: the two-rate loop (0.01 s and 0.05 s,
    offset 0.005 s) against the same loop without its discrete blocks, 300 s at dt = 1e-3;
    the requirement is a ratio of at most 1.5 (``bench/parts/two_rate.py``, also
    ``python -m bench.parts.two_rate``).
(k) ``campaign`` — the shipped 1,032-run campaign (``diagrams/campaign_uncertainty.toml``)
    swept on 2 worker processes, timed as a whole, its results checked against the last run
    of this part (a digest) and its first 16 cases recomputed one by one, bit for bit
    (``bench/parts/campaign_time.py``, also ``python -m bench.parts.campaign_time``); beside
    it the least such a sweep could take at the cost of part (f)'s hand-fused floor run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # run from a checkout: ``python bench/run_all.py``

from bench import batch_bench, envs, report, tdndo  # noqa: E402
from bench.parts.ahv_floor import part_ahvfloor  # noqa: E402
from bench.parts.ahv_job import part_ahv  # noqa: E402
from bench.parts.campaign_time import part_campaign  # noqa: E402
from bench.parts.check_time import part_check  # noqa: E402
from bench.parts.common import BENCH, log, machine_load  # noqa: E402
from bench.parts.first_run import part_first_run  # noqa: E402
from bench.parts.main_job import part_profile  # noqa: E402
from bench.parts.scaling import part_scaling  # noqa: E402
from bench.parts.stiff import part_stiff  # noqa: E402
from bench.parts.tdndo_loop import TDNDO_ENTRIES, part_tdndo  # noqa: E402
from bench.parts.two_rate import part_tworate  # noqa: E402

OUT = BENCH / "_out"
PARTS = ("tdndo", "ahv", "scaling", "profile", "batch", "ahvfloor", "check", "firstrun",
         "stiff", "tworate", "campaign")


def parse_only(only: str | None) -> tuple[set[str], set[str]]:
    """``--only`` names -> (parts, td-ndo entries)."""
    if not only:
        return set(PARTS), set(TDNDO_ENTRIES)
    parts, entries = set(), set()
    for name in (s.strip() for s in only.split(",") if s.strip()):
        if name in PARTS:
            parts.add(name)
            if name == "tdndo":
                entries |= set(TDNDO_ENTRIES)
        elif name in TDNDO_ENTRIES:
            parts.add("tdndo")
            entries.add(name)
        else:
            raise SystemExit(f"--only: unknown name {name!r}; choose from "
                             f"{', '.join(PARTS + TDNDO_ENTRIES)}")
    return parts, entries


def main(argv: list[str] | None = None) -> int:
    """Run the chosen parts, write their JSON and regenerate ``bench/RESULTS.md``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="short horizons (td-ndo 10 s, AHV 5 s, scaling 1/10/100 s)")
    ap.add_argument("--skip-peers", action="store_true", help="leave out the peers")
    ap.add_argument("--only", metavar="NAME[,NAME]",
                    help=f"parts ({', '.join(PARTS)}) or td-ndo entries "
                         f"({', '.join(TDNDO_ENTRIES)})")
    ap.add_argument("--note", default="", help="a line for RESULTS.md (e.g. machine load)")
    ap.add_argument("--report-only", action="store_true",
                    help="run nothing: write RESULTS.md again from bench/_out/*.json")
    args = ap.parse_args(argv)
    if args.report_only:
        args.only = ",".join(PARTS)
    parts, entries = parse_only(args.only)
    # A quick run must never overwrite the results of a full one.
    out_dir = OUT / "quick" if args.quick else OUT
    results_md = out_dir / "RESULTS.md" if args.quick else BENCH / "RESULTS.md"
    out_dir.mkdir(parents=True, exist_ok=True)
    session = {"started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "quick": args.quick,
               "note": args.note, "argv": sys.argv[1:], "load_before": machine_load()}
    status = 0
    runners: dict[str, Callable[[], dict[str, Any]]] = {
        "tdndo": lambda: part_tdndo(10.0 if args.quick else tdndo.T_END, entries,
                                    args.skip_peers),
        "ahv": lambda: part_ahv(5.0 if args.quick else 300.0),
        "scaling": lambda: part_scaling((10, 100, 1000),
                                        (1.0, 10.0, 100.0) if args.quick
                                        else (10.0, 100.0, 1000.0),
                                        compile_budget=120.0 if args.quick else 300.0),
        "batch": lambda: batch_bench.part_batch(2.0 if args.quick else 20.0,
                                                (1, 10, 100) if args.quick
                                                else batch_bench.SIZES),
        "profile": lambda: part_profile(2.0 if args.quick else 30.0,
                                        job_t_end=5.0 if args.quick else None,
                                        job_runs=1 if args.quick else 3),
        "ahvfloor": lambda: (part_ahvfloor(160.0, runs=1, rounds=9) if args.quick
                             else part_ahvfloor(300.0)),
        "check": lambda: part_check(runs=1 if args.quick else 3),
        "firstrun": part_first_run,
        "stiff": lambda: part_stiff(300.0 if args.quick else 3000.0,
                                    rounds=1 if args.quick else 3),
        "tworate": lambda: part_tworate(30.0 if args.quick else 300.0,
                                        rounds=1 if args.quick else 5),
        "campaign": lambda: part_campaign(2, check_cases=4 if args.quick else 16,
                                          limit=8 if args.quick else None),
    }
    for part in PARTS:
        if part not in parts or args.report_only:
            continue
        try:
            res = runners[part]()
        except Exception:  # noqa: BLE001 - one failed part must not lose the others
            status = 1
            res = {"status": "failed", "error": traceback.format_exc()}
            log(f"part {part} FAILED:\n{res['error']}")
        res["session"] = session
        res["finished"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        if part == "tdndo" and entries != set(TDNDO_ENTRIES):
            res = merge_previous(res, out_dir / "tdndo.json")
        (out_dir / f"{part}.json").write_text(json.dumps(res, indent=2, default=_json_default)
                                              + "\n")
        log(f"written {(out_dir / f'{part}.json').relative_to(ROOT)}")
    saved = _load(out_dir / "machine.json") if args.report_only else None
    if saved:  # the machine and revision of the run, not of this re-rendering
        machine = {**saved, "date": time.strftime("%Y-%m-%d %H:%M %Z")}
    else:
        machine = report.machine_info({e.name: e.versions() for e in
                                       (envs.PEERS_ENV, envs.SIMUPY_ENV)})
        (out_dir / "machine.json").write_text(json.dumps(machine, indent=2) + "\n")
    text = report.render({p: _load(out_dir / f"{p}.json") for p in PARTS}, machine)
    results_md.write_text(text)
    log(f"written {results_md.relative_to(ROOT)}")
    return status


def merge_previous(res: dict[str, Any], path: Path) -> dict[str, Any]:
    """With ``--only <entry>``, keep the other entries of the last td-ndo run (marked)."""
    prev = _load(path)
    if not prev or prev.get("t_end") != res.get("t_end"):
        return res
    for k, v in prev.items():
        if k not in res and isinstance(v, dict) and k not in ("session", "reference"):
            res[k] = {**v, "from_earlier_run": prev.get("finished")}
    return res


def _load(path: Path) -> dict[str, Any] | None:
    with contextlib.suppress(OSError, json.JSONDecodeError):
        return json.loads(path.read_text())
    return None


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return str(v)


if __name__ == "__main__":
    raise SystemExit(main())
