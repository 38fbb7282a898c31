"""``bench/RESULTS.md`` from the JSON of a run (``bench/_out/<part>.json``)."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def machine_info(peer_envs: dict[str, dict[str, str]]) -> dict[str, Any]:
    """nproc, CPU model, interpreter and library versions, the blocksim revision, date."""
    import numpy
    import scipy

    def version(mod: str) -> str:
        try:
            return __import__(mod).__version__
        except Exception:  # noqa: BLE001 - optional packages: report their absence
            return "not installed"

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                         text=True, cwd=ROOT, check=False).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, cwd=ROOT, check=False).stdout
    return {
        "nproc": os.cpu_count(), "cpu": cpu, "platform": platform.platform(),
        "python": platform.python_version(), "numpy": numpy.__version__,
        "scipy": scipy.__version__, "numba": version("numba"), "control": version("control"),
        "blocksim_rev": rev + (" with uncommitted changes" if dirty.strip() else ""),
        "date": time.strftime("%Y-%m-%d %H:%M %Z"), "peer_envs": peer_envs,
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE", ""),
    }


# -- formatting -----------------------------------------------------------------------------------
def _s(v: float | None, digits: int = 3) -> str:
    """Seconds with sensible precision."""
    if v is None:
        return "–"
    if v >= 100:
        return f"{v:.0f}"
    if v >= 10:
        return f"{v:.1f}"
    return f"{v:.{digits}f}"


def _e(v: float | None) -> str:
    return "–" if v is None else f"{v:.1e}"


def _x(num: float | None, den: float | None) -> str:
    return "–" if not num or not den else f"{num / den:.2f}×"


def _cell(entry: dict[str, Any] | None, what: str = "wall") -> str:
    """A time cell: median, number of runs, or the entry's status."""
    if not entry:
        return "not run"
    if entry.get("status") != "ok":
        return entry.get("status", "?")
    n = len(entry.get("runs", [])) or 1
    mark = " †" if entry.get("from_earlier_run") else ""
    return f"{_s(entry['wall_s'])} s ({'median of ' + str(n) if n > 1 else '1 run'}){mark}"


def _ok(entry: dict[str, Any] | None) -> bool:
    return bool(entry) and entry.get("status") == "ok"


def _wall(entry: dict[str, Any] | None) -> float | None:
    return entry["wall_s"] if _ok(entry) else None


def _fast_note(bf: dict[str, Any]) -> str:
    """First-call times of the fast path and whether its compiled plan came from the cache."""
    parts = []
    for key in ("rk4", "adaptive"):
        e = bf.get(key) or {}
        if _ok(e) and e.get("first_call_s") is not None:
            fp = e.get("fast_path") or {}
            used = "" if fp.get("used", True) else ", NOT USED: " + str(fp.get("reason"))
            cache = f", plan cache {fp['cache']}" if fp.get("cache") else ""
            parts.append(f"{key}: first call {_s(e['first_call_s'])} s{cache}{used}")
    return "; ".join(parts)


# -- part (a) -------------------------------------------------------------------------------------
def _tdndo(d: dict[str, Any]) -> list[str]:
    fl = d.get("floors", {})
    b, bf = d.get("blocksim", {}), d.get("blocksim_fast", {})
    rows: list[tuple[str, dict | None, dict | None, str]] = [
        ("numba-compiled fused RHS + RK4 loop (floor) / solve_ivp on a numba RHS",
         fl.get("numba_rk4"), fl.get("numba_ivp"),
         (f"compile {_s(fl['numba_rk4'].get('compile_s'))} s, not in the time"
          if _ok(fl.get("numba_rk4")) else "")),
        ("hand-fused Python RHS, plain Python RK4 loop (floor) / solve_ivp RK45 on it",
         fl.get("python_rk4"), fl.get("python_ivp"), ""),
        ("**blocksim fast path** (TOML file)", bf.get("rk4"), bf.get("adaptive"),
         (bf.get("rk4") or {}).get("note", "") or _fast_note(bf)),
        ("**blocksim plain path** (TOML file)", b.get("rk4"), b.get("adaptive"),
         f"load + build {_s(b.get('build_s'))} s, not in the time" if b else ""),
    ]
    names = {"pathsim": "PathSim", "bdsim": "bdsim", "control": "python-control interconnect",
             "simupy": "SimuPy"}
    for k, label in names.items():
        p = d.get(k)
        if p:
            ver = (p.get("rk4") or {}).get("version") or (p.get("adaptive") or {}).get("version")
            mark = " †" if p.get("from_earlier_run") else ""  # merged by --only
            rows.append((f"{label} {ver or ''}".strip() + mark, p.get("rk4"), p.get("adaptive"),
                         (p.get("rk4") or {}).get("note", "") if not _ok(p.get("rk4")) else ""))
    out = [
        f"Horizon 0..{d['t_end']:g} s, 8 states; y1 logged every {d['log_dt']:g} s by every "
        f"engine. Reference: DOP853 rtol 1e-10 / atol 1e-12 on the fused RHS, "
        f"y1({d['t_end']:g}) = {d['reference']['y1_end']:.7f} "
        f"({_s(d['reference']['wall_s'])} s, {d['reference']['n_rhs']} RHS evaluations).",
        "",
        "| engine | RK4, dt = 1e-3 | max \\|y1 - y1_ref\\| | µs per RHS evaluation | adaptive "
        "RK45-class, rtol 1e-6 / atol 1e-8 | RHS evaluations | max \\|y1 - y1_ref\\| | note |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, rk, ad, note in rows:
        us = f"{rk['us_per_rhs']:.2f}" if _ok(rk) and rk.get("us_per_rhs") else "–"
        err_rk = _e(rk.get("max_err_y1")) if _ok(rk) else "–"
        n_ad = ad.get("n_rhs") if _ok(ad) and ad.get("n_rhs") else "–"
        err_ad = _e(ad.get("max_err_y1")) if _ok(ad) else "–"
        out.append(f"| {label} | {_cell(rk)} | {err_rk} | {us} | {_cell(ad)} | {n_ad} | "
                   f"{err_ad} | {note} |")
    n_steps = int(round(d["t_end"] / d["dt"]))
    out += ["", f"µs per RHS evaluation = RK4 wall time / (4 × {n_steps:,}) (the whole run, "
            "integrator and logging included). Peers' times include building their diagram "
            "(milliseconds); blocksim's load-and-build time is listed apart. The adaptive "
            "solvers: blocksim, bdsim and python-control use scipy's RK45, PathSim its RKDP54, "
            "SimuPy scipy's `ode` dopri5 — all Dormand–Prince 5(4).", ""]
    # ratios
    nrk, nad = fl.get("numba_rk4"), fl.get("numba_ivp")
    prk, pad = fl.get("python_rk4"), fl.get("python_ivp")
    out += ["**Ratios (this run)**", "", "| ratio | RK4 | adaptive | target |",
            "|---|---|---|---|",
            f"| blocksim fast / numba floor | {_x(_wall(bf.get('rk4')), _wall(nrk))} | "
            f"{_x(_wall(bf.get('adaptive')), _wall(nad))} | ≤ 3× (RK4) |",
            f"| blocksim plain / Python floor | {_x(_wall(b.get('rk4')), _wall(prk))} | "
            f"{_x(_wall(b.get('adaptive')), _wall(pad))} | ≤ 3× (RK4) |",
            f"| blocksim adaptive / solve_ivp on the fused Python RHS | – | "
            f"plain {_x(_wall(b.get('adaptive')), _wall(pad))}, fast "
            f"{_x(_wall(bf.get('adaptive')), _wall(pad))} | ≤ 2× |"]
    for k, label in names.items():
        p = d.get(k)
        if not p:
            continue
        out.append(f"| {label} / blocksim plain | {_x(_wall(p.get('rk4')), _wall(b.get('rk4')))}"
                   f" | {_x(_wall(p.get('adaptive')), _wall(b.get('adaptive')))} | |")
        if _ok(bf.get("rk4")):
            out.append(f"| {label} / blocksim fast | "
                       f"{_x(_wall(p.get('rk4')), _wall(bf.get('rk4')))} | "
                       f"{_x(_wall(p.get('adaptive')), _wall(bf.get('adaptive')))} | |")
    if any(isinstance(v, dict) and v.get("from_earlier_run") for v in d.values()):
        when = sorted({v["from_earlier_run"] for v in d.values()
                       if isinstance(v, dict) and v.get("from_earlier_run")})
        out += ["", "† from an earlier run of the suite (finished "
                + ", ".join(when) + "; `--only` re-ran the other entries)."]
    return out


# -- part (b) -------------------------------------------------------------------------------------
def _ahv(d: dict[str, Any]) -> list[str]:
    out = [f"`diagrams/fig1_ahv_dsc_ndo.toml`, 0..{d['t_end']:g} s, its own solver settings "
           f"({d['solver']}), logging every signal every {d['log_dt']:g} s as the main job "
           f"does; load and build {_s(d['build_s'])} s (once for all runs).", "",
           "| run | plain path | RHS evaluations | µs per RHS | fast path | max \\|V - V_ref\\| "
           "[m/s] | max \\|h - h_ref\\| [m] |", "|---|---|---|---|---|---|---|"]
    plain, fast = d.get("plain", {}), d.get("fast", {})
    for lam, r in (plain.get("runs") or {}).items():
        f = (fast.get("runs") or {}).get(lam)
        fcell = f"{_s(f['wall_s'])} s" if f else fast.get("status", "–")
        out.append(f"| Lambda = {lam} % | {_s(r['wall_s'])} s | {r['n_rhs']} | "
                   f"{r['us_per_rhs']:.1f} | {fcell} | {r['max_abs_eV']:.4f} | "
                   f"{r['max_abs_eh']:.4f} |")
    ftotal = f"{_s(fast['total_s'])} s" if fast.get("total_s") else fast.get("status", "–")
    out.append(f"| **three runs** | **{_s(plain.get('total_s'))} s** | | | **{ftotal}** | | |")
    if fast.get("first_call_s") is not None:
        out += ["", f"Fast path: first call (compile or cache load) "
                f"{_s(fast['first_call_s'])} s before the three runs."]
    if not d.get("fast_available"):
        out += ["", f"Fast path: {fast.get('note', 'not available')}."]
    acc = d.get("accuracy")
    if acc:
        ref = acc["reference"]
        out += ["", f"**Adaptive vs fixed step at Lambda = {acc['lambda']:g} %**, against RK4 "
                f"dt = 1e-4 on the {ref['path']} path ({_s(ref['wall_s'])} s, "
                f"{ref['n_rhs']} RHS evaluations): max \\|V - V_ref\\| = "
                f"{ref['max_abs_eV']:.6f} m/s, max \\|h - h_ref\\| = {ref['max_abs_eh']:.6f} m.",
                "", "| run (plain path) | wall | RHS evaluations | max \\|V - V_ref\\| | deviation "
                "| max \\|h - h_ref\\| | deviation | within 1 % |",
                "|---|---|---|---|---|---|---|---|"]
        for name, r in acc["runs"].items():
            out.append(f"| {name} | {_s(r['wall_s'])} s | {r['n_rhs']} | "
                       f"{r['max_abs_eV']:.6f} | {100 * r['rel_dev_max_abs_eV']:.3f} % | "
                       f"{r['max_abs_eh']:.6f} | {100 * r['rel_dev_max_abs_eh']:.3f} % | "
                       f"{'yes' if r['agrees_1pct'] else 'no'} |")
        n_log = int(round(d["t_end"] / d["log_dt"])) + 1
        out += ["", "Where the time goes: each run's wall time is its RHS evaluations times "
                "the µs per evaluation in the table (the solver's own work and the logging of "
                f"{n_log:,} samples of every signal are included in that figure), so the number "
                "of evaluations a solver setting needs is what sets the cost."]
    return out


# -- part (c) -------------------------------------------------------------------------------------
def _scaling(d: dict[str, Any]) -> list[str]:
    out = ["Chains of units Sum → Gain → Saturation → Integrator → LTI(1/(s² + 1.4 s + 1)), "
           "each unit's Integrator fed back to its Sum and its LTI feeding the next unit, "
           "closed into a ring; written as TOML text and loaded with `DiagramFile.parse`. "
           "Build = parse + build (flatten, check, schedule, code generation). Cost per RHS "
           "evaluation from an RK4 run (median of 3).", "",
           "| blocks | states | build | plain: µs per RHS | µs per block | fast: µs per RHS "
           "| fast: first call (compile, or load of the cached plan) |",
           "|---|---|---|---|---|---|---|"]
    for _n, r in d.get("sizes", {}).items():
        p, f = r.get("plain", {}), r.get("fast", {})
        fus = format(f["us_per_rhs"], ".2f") if _ok(f) else f.get("status", "–")
        if not _ok(f) and f.get("note"):
            fus += ": " + f["note"].strip().splitlines()[0]
        ffc = f"{_s(f.get('first_call_s'))} s" if _ok(f) else "–"
        out.append(f"| {r['blocks']} | {r['states']} | {_s(r['build_s'])} s | "
                   f"{p['us_per_rhs']:.1f} | {p['us_per_block']:.2f} | {fus} | {ffc} |")
    out += ["", "Horizon: the td-ndo loop from its TOML file, RK4 at dt = 1e-3, y1 logged at "
            "10 Hz (median of 3 runs, 1 above 20 s).", "",
            "| horizon | plain path | s per simulated s | fast path | s per simulated s |",
            "|---|---|---|---|---|"]
    for T, r in d.get("horizons", {}).items():
        p, f = r.get("plain", {}), r.get("fast", {})
        out.append(f"| {T} s | {_cell(p)} | {p.get('s_per_sim_s', 0):.4f} | {_cell(f)} | "
                   f"{(format(f['s_per_sim_s'], '.5f')) if _ok(f) else '–'} |")
    return out


# -- part (d) -------------------------------------------------------------------------------------
#: Rows of the main-job phase table: key in ``median_s`` -> what it covers.
_PHASE_ROWS = {
    "startup": "start-up: interpreter, imports, reading the file, building the model",
    "simulations": "the simulations (the first loads the compiled plan)",
    "metrics": "signal columns and metrics",
    "npz": "`result.npz` (one per Lambda; written beside the next run: the wait for it)",
    "csv": "`signals.csv` (one per Lambda; written beside the next run: the wait for it)",
    "figures": "Figs. 3-19 (17 PNGs, drawn by worker processes: the wait after the last run)",
    "summary": "`summary.json` and the printed table",
}


def _main_job(j: dict[str, Any] | None) -> list[str]:
    """The whole main-job command by phase (absent in results written before it existed)."""
    if not j:
        return []
    if j.get("status") == "failed":
        return ["The main-job command failed:", "", "```", j.get("error", "").strip(), "```", ""]
    med, runs = j["median_s"], j["runs"]
    tot = med["total"] or 1.0
    horizon = "the file's 300 s" if j.get("t_end") is None else f"0..{j['t_end']:g} s"
    out = [f"The whole command `{j['command']}` ({horizon}, warm cache, a fresh interpreter "
           f"each time), {'medians of ' + str(len(runs)) + ' runs' if len(runs) > 1 else '1 run'}: "
           f"{_s(med['total'])} s (runs: {', '.join(_s(r['total']) for r in runs)} s).", "",
           "| phase | wall time | share |", "|---|---|---|"]
    for key, what in _PHASE_ROWS.items():
        if key in med:
            out.append(f"| {what} | {_s(med[key])} s | {100 * med[key] / tot:.0f} % |")
    if "median_total_over_runs" in j:
        out += ["", f"The runs' own `wall_time` in `summary.json`: {_s(med['runs_wall_time'])} s "
                f"summed (median); the whole command is {j['median_total_over_runs']:.2f}x that "
                "(the median of the runs' ratios)."]
    sizes = j.get("bytes_by_type") or {}
    if sizes:
        out += ["", "Files written: " + ", ".join(
            f"{k} {v / 1e6:.1f} MB" for k, v in sorted(sizes.items())) + "."]
    return out + [""]


def _profile(d: dict[str, Any]) -> list[str]:
    tot = d["profiled_total_s"] or 1.0
    out = _main_job(d.get("main_job"))
    out += [f"cProfile of one main-job run (Lambda = {d['lambda']:g} %, plain path, file "
            f"settings) over 0..{d['t_end']:g} s: {d['n_rhs']} RHS evaluations, "
            f"{_s(d['wall_s_profiled'])} s under the profiler (which slows Python calls, so the "
            "shares matter here, not the seconds).", "",
            "| source file | own time | share |", "|---|---|---|"]
    for f in d["files"][:10]:
        out.append(f"| `{f['file']}` | {f['tottime_s']:.2f} s | "
                   f"{100 * f['tottime_s'] / tot:.1f} % |")
    out += ["", "| function | calls | own time | share | with callees |", "|---|---|---|---|---|"]
    for f in d["top_functions"]:
        out.append(f"| `{f['function']}` | {f['ncalls']} | {f['tottime_s']:.2f} s | "
                   f"{100 * f['tottime_s'] / tot:.1f} % | {f['cumtime_s']:.2f} s |")
    return out


# -- the document ---------------------------------------------------------------------------------
def batch_render(d: dict[str, Any]) -> list[str]:
    """Part (e), rendered by its own module."""
    from bench import batch_bench

    return batch_bench.render(d)


def firstrun_render(d: dict[str, Any]) -> list[str]:
    """Part (h), rendered by its own module."""
    from bench.parts import first_run

    return first_run.render(d)


def check_render(d: dict[str, Any]) -> list[str]:
    """Part (g), rendered by its own module."""
    from bench.parts import check_time

    return check_time.render(d)


def stiff_render(d: dict[str, Any]) -> list[str]:
    """Part (i), rendered by its own module."""
    from bench.parts import stiff

    return stiff.render(d)


def tworate_render(d: dict[str, Any]) -> list[str]:
    """Part (j): the two-rate diagram against its continuous twin (compiled RK4)."""
    from bench.parts import two_rate

    return two_rate.render(d)


def ahvfloor_render(d: dict[str, Any]) -> list[str]:
    """Part (f), rendered by its own module."""
    from bench.parts import ahv_floor

    return ahv_floor.render(d)


def campaign_render(d: dict[str, Any], floor: dict[str, Any] | None) -> list[str]:
    """Part (k), rendered by its own module, with the least time the sweep could take if
    every case cost what part (f)'s hand-fused floor run costs (``floor``: that part)."""
    from bench.parts import campaign_time

    out = campaign_time.render(d)
    run = (floor or {}).get("floor_run") or {}
    if run.get("status") == "ok" and d.get("cases") and d.get("workers"):
        bound = d["cases"] * run["wall_s"] / d["workers"]
        out += ["", f"At the hand-fused floor's cost of one 300 s run (part (f): "
                f"{_s(run['wall_s'])} s, the same RK45 loop and settings, no signal logged "
                f"but the states), {d['cases']} runs on {d['workers']} workers would take "
                f"at least {bound:.0f} s: the floor of this sweep, against the target of "
                f"{campaign_time.TARGET_S:g} s; the sweep took {d['wall_s'] / bound:.2f}x "
                "that floor."]
    return out


def render(parts: dict[str, dict[str, Any] | None], m: dict[str, Any]) -> str:
    """The whole RESULTS.md."""
    peers = m.get("peer_envs", {})
    pv = peers.get("peers", {})
    sv = peers.get("simupy", {})
    loads = []
    for name, d in parts.items():
        if d and "load_before" in d:
            loads.append(f"{name}: {d.get('load_before')} before, {d.get('load_after')} after")
    first = next((d for d in parts.values() if d and d.get("session")), None)
    session = (first or {}).get("session", {})
    out = [
        "# blocksim benchmark results",
        "",
        "Generated by `python bench/run_all.py` (see its docstring and the README); do not edit "
        "by hand. Definition of the td-ndo loop: `bench/td-ndo-loop.md`.",
        "",
        "## Machine and versions",
        "",
        f"- {m['nproc']} cores: {m['cpu']} ({m['platform']})",
        f"- Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}, "
        f"python-control {m['control']}; blocksim {m['blocksim_rev']}",
        f"- peers (`bench/.venv-peers`): PathSim {pv.get('pathsim', '?')}, bdsim "
        f"{pv.get('bdsim', '?')}, python-control {pv.get('control', '?')}, numpy "
        f"{pv.get('numpy', '?')}, scipy {pv.get('scipy', '?')}",
        f"- SimuPy (`bench/.venv-simupy`, numpy < 2 because SimuPy 1.1.2 does not import under "
        f"numpy 2): SimuPy {sv.get('simupy', '?')}, numpy {sv.get('numpy', '?')}, scipy "
        f"{sv.get('scipy', '?')}",
        f"- run started {session.get('started', '?')}, report written {m['date']}"
        + (" (`--quick`: short horizons, not comparable)" if session.get("quick") else ""),
        "- load averages (1, 5, 15 min) per part — "
        + "; ".join(loads) + ". The machine has 2 cores and is shared with other engineers' "
        "work: a 1-minute load above 1 before a part means something else was running.",
    ]
    if m.get("openblas_coretype"):
        out.append(f"- OPENBLAS_CORETYPE={m['openblas_coretype']} was set (as on this "
                   "workplace); the td-ndo loop is scalar and does not use BLAS.")
    if session.get("note"):
        out.append(f"- note: {session['note']}")
    sections = [("tdndo", "## (a) The td-ndo loop", _tdndo),
                ("ahv", "## (b) The AHV main job", _ahv),
                ("scaling", "## (c) How cost grows", _scaling),
                ("profile", "## (d) Where the main job's time goes", _profile),
                ("batch", "## (e) Batches: runs per second", batch_render),
                ("ahvfloor", "## (f) AHV floor", ahvfloor_render),
                ("check", "## (g) blocksim check of the 2,000-block chain", check_render),
                ("firstrun", "## (h) The main job's first run, by phase", firstrun_render),
                ("stiff", "## (i) Stiff: Radau with the diagram's Jacobian", stiff_render),
                ("tworate", "## (j) Sample hits: two rates on the compiled path",
                 tworate_render),
                ("campaign", "## (k) The 1,032-run campaign on 2 workers",
                 lambda d: campaign_render(d, parts.get("ahvfloor")))]
    for key, title, fn in sections:
        d = parts.get(key)
        out += ["", title, ""]
        if not d:
            out.append("Not run yet.")
        elif d.get("status") == "failed":
            out += ["This part failed:", "", "```", d.get("error", "").strip(), "```"]
        else:
            out += fn(d)
            out += ["", f"_Part finished {d.get('finished', '?')}._"]
    return "\n".join(out) + "\n"
