"""Part ``stiff`` of the suite: Radau on the Van der Pol oscillator at mu = 1000 (rtol 1e-9),
blocksim's compiled path (the compiled Radau loop, blocksim.backends.numba.radau, given the
diagram's Jacobian by the chain rule over the plan) against ``scipy.integrate.solve_ivp`` on a
hand-fused numba RHS with its analytic Jacobian, and against blocksim without a Jacobian
(scipy's differences, ``num_jac``, which the compiled loop asks Python for).

The diagram is two integrators and one stateless block ``a = mu (1 - x1^2) x2 - x1`` that
declares its Jacobian: ``x1' = x2``, ``x2' = a``.

    python -m bench.parts.stiff [T_END [ROUNDS]]   # ROUNDS (default 5) interleaved runs
                                                   # of each entry; prints, writes
                                                   # bench/_out/stiff.json
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from typing import Any

import numpy as np

import blocksim as bs
from bench.parts.common import BENCH, log, machine_load
from blocksim.library import Integrator
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

MU = 1000.0
T_END = 3000.0  # about 1.5 periods of the relaxation oscillation (period ~ 1614 s)
X0 = (2.0, 0.0)
RTOL, ATOL = 1e-9, 1e-9

VDP_PARAMS = ParamLayout(mu=1)
(P_MU,) = VDP_PARAMS.offsets()


class VdpAccel(Block):
    """``a = mu (1 - x1^2) x2 - x1`` from inputs ``x1``, ``x2``."""

    scalar_kernel = True
    param_layout = VDP_PARAMS

    def __init__(self, mu: float = MU):
        super().__init__(inputs={"x1": Port(()), "x2": Port(())}, outputs={"a": Port(())},
                         params={"mu": float(mu)})

    @staticmethod
    def outputs(t, x, u, p):
        return np.array([p[P_MU] * (1.0 - u[0] * u[0]) * u[1] - u[0]])

    def jacobian(self, t, x, u, p):
        mu = p[P_MU]
        return {"dy_du": np.array([[-2.0 * mu * u[0] * u[1] - 1.0, mu * (1.0 - u[0] ** 2)]])}


def vdp_diagram(mu: float = MU) -> bs.Diagram:
    """The Van der Pol oscillator as a diagram of three blocks."""
    d = bs.Diagram("vdp")
    d.add("x1", Integrator(x0=X0[0]))
    d.add("x2", Integrator(x0=X0[1]))
    d.add("acc", VdpAccel(mu))
    d.connect("x2.y -> x1.u")
    d.connect("x1.y -> acc.x1")
    d.connect("x2.y -> acc.x2")
    d.connect("acc.a -> x2.u")
    return d


def fused(mu: float = MU):
    """The hand-fused numba RHS and its analytic Jacobian."""
    import numba

    @numba.njit(cache=True)
    def rhs(t, x):
        return np.array([x[1], mu * (1.0 - x[0] * x[0]) * x[1] - x[0]])

    @numba.njit(cache=True)
    def jac(t, x):
        return np.array([[0.0, 1.0], [-2.0 * mu * x[0] * x[1] - 1.0, mu * (1.0 - x[0] * x[0])]])

    return rhs, jac


def _solve_ivp(rhs, jac, t_end: float) -> tuple[float, float, Any]:
    from scipy.integrate import solve_ivp

    t0, c0 = time.perf_counter(), time.process_time()
    ref = solve_ivp(rhs, (0.0, t_end), np.array(X0), method="Radau", rtol=RTOL, atol=ATOL,
                    jac=jac)
    return time.perf_counter() - t0, time.process_time() - c0, ref


def _blocksim(model: bs.CompiledModel, t_end: float, with_jac: bool
              ) -> tuple[float, float, Any]:
    import blocksim.run.simulate as sim

    saved = sim.solver_jacobian
    if not with_jac:  # the same run with the Jacobian withheld: scipy's own differences
        sim.solver_jacobian = lambda plan, P, method: {}
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        r = bs.simulate(model, t_end, solver="Radau", rtol=RTOL, atol=ATOL, fast=True,
                        log_dt=t_end / 100)
        return time.perf_counter() - t0, time.process_time() - c0, r
    finally:
        sim.solver_jacobian = saved


def _blocksim_counts(model: bs.CompiledModel, t_end: float) -> dict[str, int]:
    """One more (untimed) run with the Jacobian calls counted: the evaluations and Jacobians
    the solver asked for, to compare with ``solve_ivp``'s ``nfev`` and ``njev`` (equal when
    the diagram's Jacobian is the analytic one)."""
    import blocksim.run.solvers as solvers

    calls = [0]
    saved = solvers.bound_jacobian

    def counted(jac, outputs, compiled):
        opts = saved(jac, outputs, compiled)
        fn = opts["jac"]

        def jac_counted(t, x):
            calls[0] += 1
            return fn(t, x)
        return {**opts, "jac": jac_counted}

    solvers.bound_jacobian = counted
    try:
        r = bs.simulate(model, t_end, solver="Radau", rtol=RTOL, atol=ATOL, fast=True,
                        log_dt=t_end / 100)
    finally:
        solvers.bound_jacobian = saved
    return {"n_rhs": int(r.meta["n_rhs"]), "n_jac": calls[0], "n_steps": int(r.meta["n_steps"])}


def part_stiff(t_end: float = T_END, rounds: int = 5) -> dict[str, Any]:
    """``rounds`` interleaved runs of each entry (after compiling and warming up): the
    median wall and CPU times, the best CPU time (the machine is shared: the least-disturbed
    run of each entry is the fairest comparison), the ratios per round, the agreement of the
    end states and the numbers of evaluations and Jacobians."""
    out: dict[str, Any] = {"mu": MU, "t_end": t_end, "rtol": RTOL, "atol": ATOL,
                           "rounds": rounds, "load_before": machine_load()}
    rhs, jac = fused()
    rhs(0.0, np.array(X0))
    jac(0.0, np.array(X0))
    model = vdp_diagram().build()
    bs.simulate(model, 1.0, solver="Radau", rtol=RTOL, atol=ATOL, fast=True)  # compile
    names = ("solve_ivp_fused_jac", "blocksim_compiled_jac", "blocksim_compiled_no_jac")
    walls: dict[str, list[float]] = {k: [] for k in names}
    cpus: dict[str, list[float]] = {k: [] for k in names}
    last: dict[str, Any] = {}
    for k in range(rounds):
        for name in names:
            if name == "solve_ivp_fused_jac":
                w, c, last[name] = _solve_ivp(rhs, jac, t_end)
            else:
                w, c, last[name] = _blocksim(model, t_end, name == "blocksim_compiled_jac")
            walls[name].append(w)
            cpus[name].append(c)
        log(f"stiff round {k + 1}: " + ", ".join(f"{n} {walls[n][-1]:.2f} s wall, "
                                                  f"{cpus[n][-1]:.2f} s CPU" for n in names))
    ref = last["solve_ivp_fused_jac"]
    out["solve_ivp_fused_jac"] = {"wall_s": statistics.median(walls["solve_ivp_fused_jac"]),
                                  "runs": walls["solve_ivp_fused_jac"],
                                  "cpu_s": statistics.median(cpus["solve_ivp_fused_jac"]),
                                  "cpu_runs": cpus["solve_ivp_fused_jac"], "nfev": int(ref.nfev),
                                  "njev": int(ref.njev), "x_end": ref.y[:, -1].tolist()}
    for key in ("blocksim_compiled_jac", "blocksim_compiled_no_jac"):
        r = last[key]
        out[key] = {"wall_s": statistics.median(walls[key]), "runs": walls[key],
                    "cpu_s": statistics.median(cpus[key]), "cpu_runs": cpus[key],
                    "n_rhs": int(r.meta["n_rhs"]), "x_end": r.X[-1].tolist(),
                    "end_error": float(np.max(np.abs(r.X[-1] - ref.y[:, -1])))}
    out["ratio_per_round"] = [a / b for a, b in zip(walls["blocksim_compiled_jac"],
                                                    walls["solve_ivp_fused_jac"], strict=True)]
    out["ratio_compiled_jac_over_solve_ivp"] = (out["blocksim_compiled_jac"]["wall_s"]
                                                / out["solve_ivp_fused_jac"]["wall_s"])
    out["cpu_ratio_per_round"] = [a / b for a, b in zip(cpus["blocksim_compiled_jac"],
                                                        cpus["solve_ivp_fused_jac"],
                                                        strict=True)]
    out["cpu_ratio_compiled_jac_over_solve_ivp"] = (out["blocksim_compiled_jac"]["cpu_s"]
                                                    / out["solve_ivp_fused_jac"]["cpu_s"])
    for key in names:
        out[key]["cpu_best_s"] = min(cpus[key])
    out["cpu_best_ratio_compiled_jac_over_solve_ivp"] = (min(cpus["blocksim_compiled_jac"])
                                                         / min(cpus["solve_ivp_fused_jac"]))
    out["blocksim_compiled_jac"].update(_blocksim_counts(model, t_end))
    out["solve_ivp_fused_jac"]["n_steps"] = int(ref.t.size - 1)
    out["load_after"] = machine_load()
    return out


def render(d: dict[str, Any]) -> list[str]:
    """The part's section of ``bench/RESULTS.md``."""
    rows = [f"Van der Pol, mu = {d['mu']:g}, 0..{d['t_end']:g} s, Radau at rtol = "
            f"{d['rtol']:g}, atol = {d['atol']:g}; median of {d['rounds']} interleaved rounds "
            "(each entry once per round).", "",
            "| entry | wall (median) | runs | CPU (best) | RHS evaluations | Jacobians | "
            "end state vs solve_ivp |",
            "|---|---|---|---|---|---|---|"]
    ref = d["solve_ivp_fused_jac"]

    def best(e: dict[str, Any]) -> str:
        return f"{e['cpu_best_s']:.2f} s" if "cpu_best_s" in e else "-"
    rows.append(f"| solve_ivp, fused numba RHS + analytic Jacobian | {ref['wall_s']:.2f} s | "
                + ", ".join(f"{v:.2f}" for v in ref["runs"])
                + f" | {best(ref)} | {ref['nfev']} | {ref['njev']} | - |")
    for key, label in (("blocksim_compiled_jac", "blocksim compiled, diagram Jacobian"),
                       ("blocksim_compiled_no_jac", "blocksim compiled, no Jacobian "
                                                    "(scipy differences)")):
        e = d[key]
        rows.append(f"| {label} | {e['wall_s']:.2f} s | "
                    + ", ".join(f"{v:.2f}" for v in e["runs"])
                    + f" | {best(e)} | {e['n_rhs']} | {e.get('n_jac', '-')} | "
                    f"{e['end_error']:.2g} |")
    rows += ["", "Ratio blocksim (diagram Jacobian) / solve_ivp: "
             f"{d['ratio_compiled_jac_over_solve_ivp']:.3f} (median wall), per round "
             + ", ".join(f"{v:.3f}" for v in d["ratio_per_round"]) + "."]
    if "cpu_ratio_compiled_jac_over_solve_ivp" in d:
        rows[-1] += (f" Process CPU time: {d['cpu_ratio_compiled_jac_over_solve_ivp']:.3f} "
                     "(median), per round "
                     + ", ".join(f"{v:.3f}" for v in d["cpu_ratio_per_round"]) + ".")
    if "cpu_best_ratio_compiled_jac_over_solve_ivp" in d:
        rows[-1] += (" Best CPU time of each: "
                     f"{d['cpu_best_ratio_compiled_jac_over_solve_ivp']:.3f}. Load "
                     f"{d.get('load_before')} before, {d.get('load_after')} after.")
    return rows


def main() -> int:
    """Run the part, print it, write ``bench/_out/stiff.json``."""
    res = part_stiff(float(sys.argv[1]) if len(sys.argv) > 1 else T_END,
                     int(sys.argv[2]) if len(sys.argv) > 2 else 5)
    path = BENCH / "_out" / "stiff.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
