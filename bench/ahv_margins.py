"""The Figure 1 loop's stability margins at the actuators, and their check by simulation.

The loop of ``diagrams/fig1_ahv_dsc_ndo.toml`` is broken at each actuator command after the
saturation, ``sat.y[0]`` (beta_c) and ``sat.y[1]`` (delta_e), one at a time with the other
closed, and at both at once (``sat.y``, the MIMO loop): loop transfers by
:func:`blocksim.analysis.loops.loop_transfer` (convention: the loop is ``u = -L u``), margins
by :func:`blocksim.analysis.margins.loop_margins` (python-control's ``stability_margins`` and
disk margins). Operating points: the trim state at t = 0, and the states of the main job's
trajectory (Lambda = 5 %, the file's RK45 settings) at t = 2, 150 and 300 s.

The check: a small sinusoid added to delta_e after the saturation (every reader of ``sat.y``
sees it, as at the analysis point), at three frequencies around the crossover, simulated with
the nonlinear loop from the operating point and without it; from the difference of the two
runs, the loop gain at the injection frequency is ``-Y/U`` (``Y``: the controller's delta_e,
``U``: delta_e as the plant gets it, Fourier coefficients over whole periods after the start).

    python -m bench.ahv_margins                      # table and check, printed
    python -m bench.ahv_margins --update-doc         # also the section of docs/paper-scenario.md
                                                     # and the Bode figures in docs/figures/
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import blocksim as bs
from blocksim.analysis.linearize import linearize
from blocksim.analysis.loops import loop_transfer
from blocksim.analysis.margins import LoopMargins, bode_figure, loop_margins
from blocksim.files import load_file
from blocksim.library import Sum
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

ROOT = Path(__file__).resolve().parents[1]
TOML = ROOT / "diagrams" / "fig1_ahv_dsc_ndo.toml"
DOC = ROOT / "docs" / "paper-scenario.md"
FIGURES = ROOT / "docs" / "figures"
OUT = ROOT / "bench" / "_out"
TIMES = (2.0, 150.0, 300.0)
ACTUATORS = {"beta_c": "sat.y[0]", "delta_e": "sat.y[1]"}
BEGIN, END = "<!-- ahv-margins:begin -->", "<!-- ahv-margins:end -->"

SINE_PARAMS = ParamLayout(amp=1, w=1, t0=1)
P_AMP, P_W, P_T0 = SINE_PARAMS.offsets()


class ElevatorSine(Block):
    """``[0, amp sin(w (t - t0))]`` for ``t >= t0`` (zero before): the delta_e injection."""

    scalar_kernel = True
    param_layout = SINE_PARAMS

    def __init__(self, amp: float = 0.0, w: float = 1.0, t0: float = 0.0):
        super().__init__(outputs={"y": Port((2,), reads=())},
                         params={"amp": float(amp), "w": float(w), "t0": float(t0)})

    @staticmethod
    def outputs(t, x, u, p):
        s = 0.0
        if t >= p[P_T0]:
            s = p[P_AMP] * math.sin(p[P_W] * (t - p[P_T0]))
        return np.array([0.0, s])

    def breakpoints(self, p: np.ndarray) -> list[float]:
        """The injection starts at ``t0``."""
        return [float(p[P_T0])]


@dataclass
class PointMargins:
    """The margins of one operating point."""

    label: str
    t: float
    loops: dict[str, LoopMargins]
    closed_loop_max_real: float
    transfers: dict[str, Any]


def trajectory_states(spec: Any, times: tuple[float, ...]) -> dict[float, np.ndarray]:
    """The main job's states at ``times`` (one run over the longest, the file's settings)."""
    model = spec.build(None, {})
    settings = spec.solver_settings(None, {})
    kw = settings.simulate_kwargs()
    kw.update(log_dt=1.0, log=["plant.x"])
    r = bs.simulate(model, max(times), **kw)
    return {t: r.X[int(np.argmin(np.abs(r.t - t)))].copy() for t in times}


def margins_at(model: bs.CompiledModel, label: str, t: float, x: np.ndarray,
               omega: np.ndarray) -> PointMargins:
    """The SISO loops at each actuator (the other closed) and the MIMO loop at both."""
    loops, transfers = {}, {}
    for name, point in ACTUATORS.items():
        L = loop_transfer(model, point, x, t=t)
        transfers[name] = L
        loops[name] = loop_margins(L, name, omega)
    L = loop_transfer(model, "sat.y", x, t=t)
    transfers["both"] = L
    loops["both"] = loop_margins(L, "both", omega)
    cl = linearize(model, x, t=t, inputs=["sat.y[1]"], outputs=["sat.y[1]"])
    worst = float(np.max(np.linalg.eigvals(np.asarray(cl.A)).real))
    return PointMargins(label, t, loops, worst, transfers)


def injection_diagram(spec: Any, overrides: dict[str, Any], amp: float, w: float,
                      t0: float) -> bs.Diagram:
    """The file's diagram with ``ElevatorSine`` added to ``sat.y`` for every reader."""
    d = spec.diagram(None, overrides)
    readers = [wr for wr in d.wires if wr.src.block == "sat" and wr.src.port == "y"]
    d.wires = [wr for wr in d.wires if wr not in readers]
    d.add("inj_src", ElevatorSine(amp, w, t0))
    d.add("inj", Sum("++", shape=2))
    d.connect("sat.y -> inj.u1")
    d.connect("inj_src.y -> inj.u2")
    for wr in readers:
        d.connect(f"inj.y -> {wr.dst}")
    return d


def injection_model(spec: Any, overrides: dict[str, Any]) -> bs.CompiledModel:
    """:func:`injection_diagram` built, the sinusoid off (``inj_src.amp = 0``)."""
    return injection_diagram(spec, overrides, 0.0, 1.0, 0.0).build()


def measured_loop(spec: Any, overrides: dict[str, Any], t0: float, x0: dict[str, np.ndarray],
                  w: float, amp: float, periods: int, settle: int,
                  model: bs.CompiledModel | None = None, samples: int = 200) -> complex:
    """``L(jw)`` at delta_e from two nonlinear runs from ``t0`` and the state ``x0`` (per
    block), with and without the sinusoid: ``-Y/U`` over ``periods`` whole periods after
    ``settle`` periods, ``samples`` per period (the trapezoid rule over whole periods is exact
    for the fundamental). ``model``: the :func:`injection_model` (built if not given)."""
    model = model or injection_model(spec, overrides)
    settings = spec.solver_settings(None, overrides)
    period = 2 * math.pi / w
    t_end = t0 + (settle + periods) * period
    runs = []
    for a in (amp, 0.0):
        kw = settings.simulate_kwargs()
        kw.update(t_start=t0, log_dt=period / samples, log=["sat.y", "inj.y"], x0=x0,
                  max_step=min(kw.get("max_step", math.inf), period / 20.0),
                  params={"inj_src.amp": a, "inj_src.w": w, "inj_src.t0": t0})
        runs.append(bs.simulate(model, t_end, **kw))
    r1, r0 = runs
    t = r1.t
    keep = (t >= t0 + settle * period - 1e-9) & (t <= t_end + 1e-9)
    ts = t[keep]
    dy = (r1["sat.y"][:, 1] - r0["sat.y"][:, 1])[keep]
    du = (r1["inj.y"][:, 1] - r0["inj.y"][:, 1])[keep]
    e = np.exp(-1j * w * ts)
    wts = np.full(ts.size, 1.0)
    wts[0] = wts[-1] = 0.5  # trapezoid over whole periods
    Y, U = np.sum(wts * dy * e), np.sum(wts * du * e)
    return complex(-Y / U)


def per_block(model: bs.CompiledModel, x: np.ndarray) -> dict[str, np.ndarray]:
    """A full state vector of ``model`` as ``{block: values}``."""
    return {name: x[sl].copy() for name, sl in model.state_slices.items()}


def fmt(v: float, digits: int = 3) -> str:
    """A table cell."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if v == math.inf:
        return "inf"
    return f"{v:.{digits}g}"


def margins_table(points: list[PointMargins]) -> str:
    """The Markdown table of all operating points."""
    rows = ["| operating point | loop | gain margin (dB) at rad/s | phase margin (deg) at rad/s "
            "| delay margin (s) | disk margin: gain, phase (deg) | closed loop max Re |",
            "|---|---|---|---|---|---|---|"]
    for pm in points:
        for name in ("beta_c", "delta_e", "both"):
            m = pm.loops[name]
            label = "beta_c and delta_e (MIMO)" if name == "both" else name
            if name == "both":
                gm = ph = dl = "-"
            else:
                gm = f"{fmt(m.gain_margin_db)} at {fmt(m.w_phase)}"
                ph = f"{fmt(m.phase_margin)} at {fmt(m.w_gain)}"
                dl = fmt(m.delay_margin)
            disk = (f"{fmt(m.disk_margin)}: x[{fmt(1 / m.disk_gain_margin)}, "
                    f"{fmt(m.disk_gain_margin)}], ±{fmt(m.disk_phase_margin)}")
            rows.append(f"| {pm.label} | {label} | {gm} | {ph} | {dl} | {disk} | "
                        f"{fmt(pm.closed_loop_max_real)} |")
    return "\n".join(rows)


def check_table(checks: list[dict[str, Any]]) -> str:
    """The Markdown table of the simulated cross-check."""
    rows = ["| operating point | w (rad/s) | \\|L\\| linear | \\|L\\| simulated | gain error "
            "| phase linear (deg) | phase simulated (deg) | phase error (deg) |",
            "|---|---|---|---|---|---|---|---|"]
    for c in checks:
        rows.append(f"| {c['point']} | {c['w']:.4g} | {abs(c['linear']):.5g} | "
                    f"{abs(c['simulated']):.5g} | {100 * c['gain_error']:+.3f} % | "
                    f"{math.degrees(np.angle(c['linear'])):.3f} | "
                    f"{math.degrees(np.angle(c['simulated'])):.3f} | "
                    f"{c['phase_error_deg']:+.3f} |")
    return "\n".join(rows)


def sine_checks(spec: Any, label: str, overrides: dict[str, Any], t0: float,
                x0: dict[str, np.ndarray], L: Any, wc: float, amp: float = 1e-4
                ) -> list[dict[str, Any]]:
    """The delta_e loop at 0.5, 1 and 2 times its crossover ``wc``, simulated against
    ``L``."""
    out = []
    model = injection_model(spec, overrides)
    for w in (0.5 * wc, wc, 2.0 * wc):
        sim = measured_loop(spec, overrides, t0, x0, w, amp, periods=6, settle=10,
                            model=model)
        lin = complex(np.asarray(L(1j * w)).reshape(-1)[0])
        out.append({"point": label, "w": w, "linear": lin, "simulated": sim,
                    "gain_error": abs(sim) / abs(lin) - 1.0,
                    "phase_error_deg": math.degrees(np.angle(sim / lin))})
    return out


def run(update_doc: bool = False) -> dict[str, Any]:
    """Everything: margins at the four points, the check at trim and at t = 2 s, figures."""
    warnings.simplefilter("ignore", RuntimeWarning)
    t_start = time.perf_counter()
    spec = load_file(TOML)
    model = spec.build(None, {})
    omega = np.logspace(-3, 2, 600)
    states = trajectory_states(spec, TIMES)
    points = [margins_at(model, "trim, t = 0", 0.0, model.initial_state(), omega)]
    points += [margins_at(model, f"t = {t:g} s", t, states[t], omega) for t in TIMES]
    # The check at trim with the commanded steps removed (so the state stays at trim), and on
    # the main job's trajectory at t = 2 s (the steps in progress).
    trim_ov = {"V_final": spec.parameter_values()["V0"], "h_final": spec.parameter_values()["h0"]}
    m0 = spec.build(None, trim_ov)
    x_trim = m0.initial_state()
    L_trim = loop_transfer(m0, ACTUATORS["delta_e"], x_trim, t=0.0)
    wc_trim = loop_margins(L_trim, "delta_e", omega).w_gain
    checks = sine_checks(spec, "trim (no steps)", trim_ov, 0.0, per_block(m0, x_trim), L_trim,
                         wc_trim)
    p2 = points[1]
    checks += sine_checks(spec, "t = 2 s", {}, 2.0, per_block(model, states[2.0]),
                          p2.transfers["delta_e"], p2.loops["delta_e"].w_gain)
    res = {"points": [{"label": p.label, "t": p.t, "closed_loop_max_real":
                       p.closed_loop_max_real,
                       "loops": {k: vars(v) for k, v in p.loops.items()}} for p in points],
           "checks": [{**c, "linear": [c["linear"].real, c["linear"].imag],
                       "simulated": [c["simulated"].real, c["simulated"].imag]}
                      for c in checks],
           "wall_s": time.perf_counter() - t_start}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "ahv_margins.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    tables = margins_table(points), check_table(checks)
    print(tables[0], "\n", tables[1], sep="\n")
    if update_doc:
        figs = []
        for p, stem in ((points[0], "trim"), (points[3], "t300")):
            path = FIGURES / f"ahv_loops_{stem}.png"
            loops = []
            for name in ("beta_c", "delta_e"):
                L = p.transfers[name].copy()
                L.name = name
                loops.append(L)
            bode_figure(loops, path,
                        np.logspace(-3, 2, 400), title=f"Figure 1 loop at the actuators, "
                                                        f"{p.label}")
            figs.append(path)
        write_section(tables, figs, res["wall_s"])
    return res


def write_section(tables: tuple[str, str], figures: list[Path], wall: float) -> None:
    """Replace the generated section of ``docs/paper-scenario.md`` between its markers."""
    text = DOC.read_text()
    figs = " ".join(f"![]({p.relative_to(DOC.parent).as_posix()})" for p in figures)
    body = (f"{BEGIN}\n\n{tables[0]}\n\nThe check by simulation (delta_e loop, the sinusoid "
            f"of 1e-4 rad at half, once and twice the crossover; 10 periods to settle, 6 "
            f"measured):\n\n{tables[1]}\n\n{figs}\n\n"
            f"(Written by `python -m bench.ahv_margins --update-doc` in {wall:.0f} s.)\n\n{END}")
    if BEGIN in text:
        head, _, rest = text.partition(BEGIN)
        _, _, tail = rest.partition(END)
        text = head + body + tail
    else:
        text = text.rstrip("\n") + "\n\n" + body + "\n"
    DOC.write_text(text)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m bench.ahv_margins [--update-doc]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--update-doc", action="store_true",
                    help="rewrite the generated section of docs/paper-scenario.md and the "
                         "Bode figures in docs/figures/")
    args = ap.parse_args(argv)
    run(args.update_doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
