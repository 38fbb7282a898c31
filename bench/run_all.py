"""The blocksim benchmark suite: one command, one session, ratios computed within one run.

Run from the repository root with blocksim's environment::

    python bench/run_all.py                  # everything (about 45 min on 2 cores)
    python bench/run_all.py --quick          # short horizons: a smoke test (about 3 min;
                                             # writes bench/_out/quick/, not RESULTS.md)
    python bench/run_all.py --skip-peers     # blocksim and the floors only
    python bench/run_all.py --report-only    # RESULTS.md again from bench/_out/*.json
    python bench/run_all.py --only tdndo     # one part (tdndo, ahv, scaling, profile, batch)
                                             # or entry (blocksim, floors, pathsim, bdsim,
                                             # control, simupy)

It writes ``bench/_out/<part>.json`` and ``bench/RESULTS.md`` (tables, machine, versions).
The peers run in their own virtual environments, created on first use (``bench/envs.py``),
each in a subprocess that times itself and prints JSON.

Parts:

(a) ``tdndo`` — the td-ndo loop of ``shared/bench/td-ndo-loop.md`` (8 states, 300 s): blocksim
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
    (``bench/batch_bench.py``: ``blocksim.batch.simulate_batch``, RK4 dt = 2e-3, a 20 s
    horizon), on the batched plain path and on the compiled path.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import statistics
import subprocess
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

import blocksim as bs  # noqa: E402
from bench import batch_bench, envs, floors, report, tdndo  # noqa: E402
from blocksim.io import DiagramFile  # noqa: E402

BENCH = ROOT / "bench"
OUT = BENCH / "_out"
TOML = ROOT / "diagrams" / "bench" / "td_ndo_loop.toml"
AHV_TOML = ROOT / "diagrams" / "fig1_ahv_dsc_ndo.toml"

#: An entry whose first run takes longer than this is run once; otherwise FAST_RUNS times.
SLOW_S = 60.0
FAST_RUNS = 5

PARTS = ("tdndo", "ahv", "scaling", "profile", "batch")
#: Address-space cap of the fast-path compilations of part (c), bytes.
MEMORY_CAP = 8 << 30
PEERS = {  # entry -> (script, environment)
    "pathsim": ("pathsim_loop.py", envs.PEERS_ENV),
    "bdsim": ("bdsim_loop.py", envs.PEERS_ENV),
    "control": ("control_loop.py", envs.PEERS_ENV),
    "simupy": ("simupy_loop.py", envs.SIMUPY_ENV),
}
TDNDO_ENTRIES = ("blocksim", "floors", *PEERS)


def log(msg: str) -> None:
    """Progress on stderr, with the time of day (a full run takes most of an hour)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# -- timing helpers -------------------------------------------------------------------------------
def repeat(fn: Callable[[], Any], runs: int = FAST_RUNS, slow: float = SLOW_S
           ) -> tuple[list[float], Any]:
    """Call ``fn`` once, and ``runs - 1`` more times if that took less than ``slow`` seconds;
    return the wall times and the last result."""
    walls: list[float] = []
    t0 = time.perf_counter()
    out = fn()
    walls.append(time.perf_counter() - t0)
    if walls[0] < slow:
        for _ in range(runs - 1):
            t0 = time.perf_counter()
            out = fn()
            walls.append(time.perf_counter() - t0)
    return walls, out


def timed(walls: list[float], **extra: Any) -> dict[str, Any]:
    """An ok entry: median wall time, all runs, and whatever else is given."""
    return {"status": "ok", "wall_s": statistics.median(walls), "runs": walls, **extra}


#: ``simulate`` takes ``fast=`` (True / False / "auto") once the fast path exists; its default
#: is "auto", so the plain path must be asked for explicitly to be measured.
HAS_FAST_OPTION = "fast" in inspect.signature(bs.simulate).parameters
PLAIN: dict[str, Any] = {"fast": False} if HAS_FAST_OPTION else {}
FAST: dict[str, Any] = {"fast": True}


def fast_kwargs_supported(model: bs.CompiledModel) -> tuple[bool, str]:
    """Whether the fast path runs ``model`` (a 1 ms run with ``fast=True`` tells, compiling
    or loading the cached plan on the way); else why not."""
    if not HAS_FAST_OPTION:
        return False, "blocksim.simulate has no fast option yet"
    try:
        bs.simulate(model, 1e-3, solver="rk4", dt=1e-3, **FAST)
    except Exception as e:  # noqa: BLE001 - any refusal means: not available, and why
        return False, f"fast=True refused: {type(e).__name__}: {e}"
    return True, ""


def machine_load() -> list[float]:
    """The 1, 5 and 15 min load averages (other work on the machine shows here)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


# -- (a) the td-ndo loop --------------------------------------------------------------------------
RK4_KW = {"solver": "rk4", "dt": tdndo.DT}
ADAPTIVE_KW = {"solver": "RK45", "rtol": tdndo.RTOL, "atol": tdndo.ATOL}


def run_blocksim(t_end: float, ref: tdndo.Reference, fast: bool) -> dict[str, Any]:
    """blocksim from the TOML file, RK4 and RK45, plain or fast path."""
    t0 = time.perf_counter()
    model = DiagramFile.read(TOML).build()
    build_s = time.perf_counter() - t0
    res: dict[str, Any] = {"build_s": build_s, "blocks": len(model.blocks),
                           "states": model.n_states}
    if fast:
        ok, why = fast_kwargs_supported(model)
        if not ok:
            return {**res, "rk4": {"status": "not available", "note": why},
                    "adaptive": {"status": "not available", "note": why}}
    extra = FAST if fast else PLAIN
    for key, kw in (("rk4", RK4_KW), ("adaptive", ADAPTIVE_KW)):
        def one(kw: dict[str, Any] = kw) -> bs.SimulationResult:
            return bs.simulate(model, t_end, log_dt=tdndo.LOG_DT, log=["y1.y"], **kw, **extra)

        first = None
        if fast:  # the first fast call may compile: time it apart from the steady state
            t0 = time.perf_counter()
            one()
            first = time.perf_counter() - t0
        walls, r = repeat(one)
        n_rhs = int(r.meta["n_rhs"])
        res[key] = timed(walls, n_rhs=n_rhs, us_per_rhs=statistics.median(walls) / n_rhs * 1e6,
                         max_err_y1=ref.error(r.t, r["y1.y"]), y1_end=float(r["y1.y"][-1]),
                         first_call_s=first, fast_path=r.meta.get("fast_path"))
        log(f"  blocksim{' fast' if fast else ''} {key}: {res[key]['wall_s']:.3f} s "
            f"(err {res[key]['max_err_y1']:.1e})")
    return res


def run_floors(t_end: float, ref: tdndo.Reference) -> dict[str, Any]:
    """The Python and numba floors, RK4 and solve_ivp RK45."""
    n_rk4 = 4 * int(round(t_end / tdndo.DT))
    out: dict[str, Any] = {}

    walls, (t, y) = repeat(lambda: tdndo.rk4_python(t_end))
    out["python_rk4"] = timed(walls, n_rhs=n_rk4, us_per_rhs=statistics.median(walls) / n_rk4
                              * 1e6, max_err_y1=ref.error(t, y), y1_end=float(y[-1]))

    def ivp(rhs: Any) -> Any:
        return tdndo.solve_ivp_fused(rhs, t_end=t_end)

    walls, s = repeat(lambda: ivp(tdndo.fused_rhs))
    out["python_ivp"] = timed(walls, n_rhs=int(s.nfev), us_per_rhs=statistics.median(walls)
                              / s.nfev * 1e6, max_err_y1=ref.error(s.t, s.y[tdndo.Y1]),
                              y1_end=float(s.y[tdndo.Y1][-1]))
    if floors.available():
        compile_s = floors.compile_floors()
        walls, (t, y) = repeat(lambda: floors.rk4_numba(t_end))
        out["numba_rk4"] = timed(walls, n_rhs=n_rk4, us_per_rhs=statistics.median(walls)
                                 / n_rk4 * 1e6, max_err_y1=ref.error(t, y),
                                 y1_end=float(y[-1]), compile_s=compile_s["rk4_loop"])
        rhs = floors.numba_rhs()
        walls, s = repeat(lambda: ivp(rhs))
        out["numba_ivp"] = timed(walls, n_rhs=int(s.nfev), us_per_rhs=statistics.median(walls)
                                 / s.nfev * 1e6, max_err_y1=ref.error(s.t, s.y[tdndo.Y1]),
                                 y1_end=float(s.y[tdndo.Y1][-1]), compile_s=compile_s["rhs"])
    else:
        for k in ("numba_rk4", "numba_ivp"):
            out[k] = {"status": "not available", "note": "numba is not installed"}
    for k, v in out.items():
        if v["status"] == "ok":
            log(f"  floor {k}: {v['wall_s']:.3f} s (err {v['max_err_y1']:.1e})")
    return out


def run_peer(name: str, method: str, t_end: float) -> dict[str, Any]:
    """One peer and method in its own environment: once, then 4 more runs if it was fast."""
    script, env = PEERS[name]
    try:
        py = env.ensure(log)
    except (subprocess.CalledProcessError, OSError) as e:
        return {"status": "failed", "note": f"environment {env.path.name}: {e}"}

    def call(repeats: int) -> dict[str, Any]:
        cmd = [str(py), str(BENCH / "peers" / script), "--method", method, "--t-end",
               str(t_end), "--repeats", str(repeats)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=7200, check=False,
                           cwd=ROOT)
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            raise RuntimeError(f"{script} exited {p.returncode}: {p.stderr.strip()[-2000:]}")
        return json.loads(lines[-1])

    try:
        first = call(1)
        runs = list(first["runs"])
        if first["wall_s"] < SLOW_S:
            more = call(FAST_RUNS - 1)
            runs += more["runs"]
            first = {**more, "runs": runs}
    except (RuntimeError, subprocess.TimeoutExpired, json.JSONDecodeError) as e:
        log(f"  {name} {method}: FAILED {e}")
        return {"status": "failed", "note": str(e)}
    n = first.get("n_rhs") or (4 * int(round(t_end / tdndo.DT)) if method == "rk4" else None)
    wall = statistics.median(runs)
    res = {**first, "status": "ok", "wall_s": wall, "runs": runs, "n_rhs": n,
           "us_per_rhs": wall / n * 1e6 if n else None}
    log(f"  {name} {method}: {wall:.3f} s (err {res['max_err_y1']:.1e})")
    return res


def part_tdndo(t_end: float, entries: set[str], skip_peers: bool) -> dict[str, Any]:
    """Part (a)."""
    log(f"(a) td-ndo loop, 0..{t_end:g} s: reference (DOP853 1e-10) ...")
    ref = tdndo.reference(t_end)
    out: dict[str, Any] = {"t_end": t_end, "dt": tdndo.DT, "rtol": tdndo.RTOL,
                           "atol": tdndo.ATOL, "log_dt": tdndo.LOG_DT,
                           "reference": {"wall_s": ref.wall_s, "n_rhs": ref.n_rhs,
                                         "y1_end": float(ref.y1(np.array([t_end]))[0])},
                           "load_before": machine_load()}
    if "blocksim" in entries:
        out["blocksim"] = run_blocksim(t_end, ref, fast=False)
        out["blocksim_fast"] = run_blocksim(t_end, ref, fast=True)
    if "floors" in entries:
        out["floors"] = run_floors(t_end, ref)
    for name in PEERS:
        if name in entries and not skip_peers:
            out[name] = {m: run_peer(name, m, t_end) for m in ("rk4", "adaptive")}
    out["load_after"] = machine_load()
    return out


# -- (b) the AHV main job -------------------------------------------------------------------------
def _ahv_run(model: bs.CompiledModel, t_end: float, lam: float, fast: bool,
             **kw: Any) -> dict[str, Any]:
    """One Figure 1 run: wall time, RHS count and the tracking errors."""
    from ahv_blocks.metrics import scenario_metrics
    from ahv_blocks.scenario import columns

    extra = FAST if fast else PLAIN
    t0 = time.perf_counter()
    r = bs.simulate(model, t_end, params={"unc.Lambda": lam}, **kw, **extra)
    wall = time.perf_counter() - t0
    t_on = float(np.asarray(model.get_param("unc.t_on")).reshape(-1)[0])
    m = scenario_metrics(columns(r), t_switch=t_on)
    n = int(r.meta["n_rhs"])
    return {"status": "ok", "wall_s": wall, "n_rhs": n, "us_per_rhs": wall / n * 1e6,
            "n_steps": int(r.meta.get("n_steps", 0)), "max_abs_eV": m["max_abs_eV"],
            "max_abs_eh": m["max_abs_eh"], "V_end": m["V_end"], "h_end": m["h_end"],
            "fast_path": r.meta.get("fast_path")}


def part_ahv(t_end: float, lambdas: tuple[float, ...] = (5.0, 10.0, 15.0),
             lam_check: float = 15.0) -> dict[str, Any]:
    """Part (b)."""
    log(f"(b) AHV main job, 0..{t_end:g} s ...")
    spec = DiagramFile.read(AHV_TOML)
    t0 = time.perf_counter()
    model = spec.build()
    build_s = time.perf_counter() - t0
    settings = spec.solver_settings()
    file_kw = settings.simulate_kwargs()
    log_dt = settings.log_dt or 0.01
    out: dict[str, Any] = {"t_end": t_end, "build_s": build_s, "solver": settings.describe(),
                           "log_dt": log_dt, "load_before": machine_load()}
    fast_ok, why = fast_kwargs_supported(model)
    out["fast_available"] = fast_ok
    for path, fast in (("plain", False), ("fast", True)):
        if fast and not fast_ok:
            out[path] = {"status": "not available", "note": why}
            continue
        runs = {}
        first_call = None
        if fast:  # compile (or load the cache) outside the timed runs, and say how long
            t0 = time.perf_counter()
            bs.simulate(model, 1e-3, **{**file_kw, "log_dt": None}, **FAST)
            first_call = time.perf_counter() - t0
        for lam in lambdas:
            runs[f"{lam:g}"] = _ahv_run(model, t_end, lam, fast, **file_kw)
            log(f"  {path} RK45 Lambda={lam:g}%: {runs[f'{lam:g}']['wall_s']:.1f} s")
        out[path] = {"status": "ok", "runs": runs, "first_call_s": first_call,
                     "total_s": sum(v["wall_s"] for v in runs.values())}
    # Adaptive against fixed step at the accuracy that matters, one Lambda.
    use_fast = fast_ok
    checks: dict[str, Any] = {}
    for dt in (2e-3, 1e-3):
        checks[f"rk4 dt={dt:g}"] = _ahv_run(model, t_end, lam_check, False, solver="rk4",
                                             dt=dt, log_dt=log_dt)
        log(f"  plain RK4 dt={dt:g}: {checks[f'rk4 dt={dt:g}']['wall_s']:.1f} s")
    plain_key = f"{lam_check:g}"
    if out["plain"].get("status") == "ok":
        checks["RK45 (file)"] = out["plain"]["runs"][plain_key]
    log(f"  RK4 dt=1e-4 reference ({'fast' if use_fast else 'plain'} path) ...")
    refrun = _ahv_run(model, t_end, lam_check, use_fast, solver="rk4", dt=1e-4, log_dt=log_dt)
    refrun["path"] = "fast" if use_fast else "plain"
    log(f"  reference: {refrun['wall_s']:.1f} s")
    for v in checks.values():
        for k in ("max_abs_eV", "max_abs_eh"):
            v[f"rel_dev_{k}"] = abs(v[k] - refrun[k]) / abs(refrun[k])
        v["agrees_1pct"] = bool(v["rel_dev_max_abs_eV"] <= 0.01
                                and v["rel_dev_max_abs_eh"] <= 0.01)
    out["accuracy"] = {"lambda": lam_check, "reference": refrun, "runs": checks}
    out["load_after"] = machine_load()
    return out


# -- (c) scaling ----------------------------------------------------------------------------------
UNIT = ("Sum", "Gain", "Saturation", "Integrator", "LTI")


def chain_toml(n_blocks: int) -> str:
    """A ring of ``n_blocks / 5`` units Sum -> Gain -> Saturation -> Integrator -> LTI, each
    unit's Integrator fed back into its Sum and its LTI feeding the next unit (3 states each).
    """
    units = max(1, n_blocks // len(UNIT))
    wires, blocks = [], []
    for k in range(units):
        wires += [f'"s{k}.y -> g{k}.u"', f'"g{k}.y -> sat{k}.u"', f'"sat{k}.y -> int{k}.u"',
                  f'"int{k}.y -> s{k}.u2"', f'"int{k}.y -> lti{k}.u"',
                  f'"lti{(k - 1) % units}.y -> s{k}.u1"']
        blocks += [f'[blocks.s{k}]\ntype = "Sum"\nsigns = "+-"\n',
                   f'[blocks.g{k}]\ntype = "Gain"\nk = 2.0\n',
                   f'[blocks.sat{k}]\ntype = "Saturation"\nlower = -1.0\nupper = 1.0\n',
                   f'[blocks.int{k}]\ntype = "Integrator"\nx0 = {0.1 * (k % 7 + 1):.1f}\n',
                   f'[blocks.lti{k}]\ntype = "LTI"\nnum = [1.0]\nden = [1.0, 1.4, 1.0]\n']
    return ("wires = [\n  " + ",\n  ".join(wires) + ",\n]\n\n"
            f'[diagram]\nname = "chain{units * len(UNIT)}"\n\n' + "\n".join(blocks))


def chain_rhs_cost(model: bs.CompiledModel, t_end: float, extra: dict[str, Any]
                   ) -> dict[str, Any]:
    """µs per RHS evaluation of ``model`` from RK4 runs over ``t_end`` (median of 3)."""
    walls, r = repeat(lambda: bs.simulate(model, t_end, solver="rk4", dt=1e-3, log_dt=t_end,
                                          **extra), runs=3)
    n_rhs = int(r.meta["n_rhs"])
    us = statistics.median(walls) / n_rhs * 1e6
    return timed(walls, n_rhs=n_rhs, us_per_rhs=us, us_per_block=us / len(model.blocks))


def chain_fast_worker(n_blocks: int, t_end: float) -> None:
    """In a subprocess: compile the chain's fast plan (timed), then its RHS cost; one JSON
    line on stdout."""
    model = DiagramFile.parse(chain_toml(n_blocks), source=f"<chain{n_blocks}>").build()
    t0 = time.perf_counter()
    bs.simulate(model, 1e-3, solver="rk4", dt=1e-3, log_dt=1e-3, **FAST)
    first = time.perf_counter() - t0
    res = chain_rhs_cost(model, t_end, FAST)
    print(json.dumps({**res, "first_call_s": first}))


def chain_fast_subprocess(n_blocks: int, t_end: float, budget: float) -> dict[str, Any]:
    """The fast path's cost for a chain, in a subprocess so that a compilation that takes
    longer than ``budget`` seconds (numba's compile time grows faster than the code) is
    stopped and reported rather than holding up the suite."""
    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); from bench.run_all import "
            f"chain_fast_worker; chain_fast_worker({n_blocks}, {t_end!r})")

    def limit_memory() -> None:
        # Compiling the 1000-block chain grew past the machine's 24 GB and was OOM-killed;
        # capped, it fails alone instead of pushing other people's processes out of memory.
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))

    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=budget, check=False, cwd=ROOT, preexec_fn=limit_memory)
    except subprocess.TimeoutExpired:
        return {"status": f"compile + runs > {budget:.0f} s (stopped)"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        why = (f"killed by signal {-p.returncode}" if p.returncode < 0
               else f"exit status {p.returncode}")
        if any(w in p.stderr for w in ("bad_alloc", "MemoryError", "out of memory")):
            why = f"compilation ran out of memory under a {MEMORY_CAP >> 30} GB cap"
        return {"status": f"failed ({why})", "note": p.stderr.strip()[-1500:]}
    return json.loads(lines[-1])


def part_scaling(sizes: tuple[int, ...], horizons: tuple[float, ...],
                 compile_budget: float = 300.0) -> dict[str, Any]:
    """Part (c)."""
    log("(c) scaling ...")
    out: dict[str, Any] = {"sizes": {}, "horizons": {}, "load_before": machine_load()}
    fast_ok: bool | None = None
    for n in sizes:
        text = chain_toml(n)
        t0 = time.perf_counter()
        spec = DiagramFile.parse(text, source=f"<chain{n}>")
        model = spec.build()
        build_s = time.perf_counter() - t0
        if fast_ok is None:
            fast_ok = fast_kwargs_supported(model)[0]
        # Enough RK4 steps for about a second of work at the plain path's expected speed.
        steps = max(200, int(2_000_000 / max(n, 1)) // 4)
        t_end = steps * 1e-3
        row: dict[str, Any] = {"blocks": len(model.blocks), "states": model.n_states,
                               "build_s": build_s}
        row["plain"] = chain_rhs_cost(model, t_end, PLAIN)
        if fast_ok:
            row["fast"] = chain_fast_subprocess(n, t_end, compile_budget)
        else:
            row["fast"] = {"status": "not available"}
        out["sizes"][str(n)] = row
        log(f"  {n} blocks: build {build_s:.2f} s, {row['plain']['us_per_rhs']:.1f} us/RHS; "
            f"fast: {row['fast'].get('us_per_rhs', row['fast'].get('status'))}")
    model = DiagramFile.read(TOML).build()
    for T in horizons:
        row = {}
        for path, extra in (("plain", PLAIN), ("fast", FAST)):
            if path == "fast" and not fast_ok:
                row[path] = {"status": "not available"}
                continue
            if path == "fast":
                bs.simulate(model, 1e-3, solver="rk4", dt=1e-3, **extra)
            walls, r = repeat(lambda t=T, e=extra: bs.simulate(
                model, t, solver="rk4", dt=tdndo.DT, log_dt=tdndo.LOG_DT, log=["y1.y"], **e),
                runs=3, slow=20.0)
            row[path] = timed(walls, n_rhs=int(r.meta["n_rhs"]),
                              s_per_sim_s=statistics.median(walls) / T)
        out["horizons"][f"{T:g}"] = row
        log(f"  horizon {T:g} s: {row['plain']['wall_s']:.2f} s")
    out["load_after"] = machine_load()
    return out


# -- (d) where the main job's time goes -----------------------------------------------------------
#: Run in a fresh interpreter by :func:`main_job_phases`: the ``blocksim run`` command in
#: process, its phase times (``ahv_blocks.scenario.PHASES``) and its wall time as JSON.
PHASE_SCRIPT = """
import json, sys, time
t0 = time.perf_counter()
from blocksim.cli import main
t1 = time.perf_counter()
rc = main(sys.argv[2:])
t2 = time.perf_counter()
from ahv_blocks import scenario
json.dump({"rc": rc, "import_s": t1 - t0, "command_s": t2 - t1,
           "phases": dict(scenario.PHASES)}, open(sys.argv[1], "w"))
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
            samples.append({"total": wall, **ph})
            log(f"  run {i + 1}: {wall:.1f} s (" + ", ".join(
                f"{k} {ph.get(k, 0.0):.2f}" for k in MAIN_JOB_PHASES) + ")")
            if i == 0:
                for f in sorted(out.rglob("*")):
                    if f.is_file():
                        key = f.suffix.lstrip(".") or f.name
                        sizes[key] = sizes.get(key, 0) + f.stat().st_size
    return {"status": "ok", "command": f"blocksim run {AHV_TOML.relative_to(ROOT)} {flag}",
            "fast": fast_ok, "fast_note": why, "t_end": t_end, "runs": samples,
            "median_s": {k: statistics.median(v.get(k, 0.0) for v in samples)
                         for k in ("total", *MAIN_JOB_PHASES)},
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


# -- main -----------------------------------------------------------------------------------------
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
