"""Part ``tworate`` of the suite: the cost of sample hits on the compiled fixed-step path.

The two-rate diagram: a plant 1/(s + 1) sampled by a hold at 0.01 s, a proportional
controller at 0.05 s (offset 0.005 s) whose held output drives the plant. Against it, the
same loop with the discrete blocks removed (a continuous gain straight on the plant
output). Both on the compiled path, RK4 at dt = 1e-3 over 300 s (300,000 steps; 30,000 +
6,000 hits). The requirement (issue #13): the two-rate run costs at most 1.5 times the
continuous one.

    python -m bench.parts.two_rate        # prints the table, writes bench/_out/tworate.json
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from typing import Any

import blocksim as bs
from bench.parts.common import BENCH, log, machine_load
from blocksim.library import ZeroOrderHold
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

T_END = 300.0
DT = 1e-3
LIMIT = 1.5


class PControl(Block):
    """``y = K (r - u)``, continuous or at a sample time."""

    scalar_kernel = True

    def __init__(self, K: float = 2.0, r: float = 1.0, Ts: float | None = None,
                 offset: float = 0.0):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()}, params={"K": K, "r": r})
        if Ts is not None:
            self.sample_time = discrete(Ts, offset)

    @staticmethod
    def outputs(t, x, u, p):
        return (p[0] * (p[1] - u[0]),)


class Lag(Block):
    """``x' = u - x``, ``y = x``."""

    scalar_kernel = True

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0] - x[0],)


def two_rate(discrete_blocks: bool = True) -> bs.Diagram:
    """The loop with its hold and sampled controller, or (``False``) without them."""
    d = bs.Diagram("two_rate" if discrete_blocks else "two_rate_continuous")
    d.add("plant", Lag())
    if discrete_blocks:
        d.add("sensor", ZeroOrderHold(0.01))
        d.add("ctrl", PControl(Ts=0.05, offset=0.005))
        d.connect("plant.y", "sensor.u")
        d.connect("sensor.y", "ctrl.u")
    else:
        d.add("ctrl", PControl())
        d.connect("plant.y", "ctrl.u")
    d.connect("ctrl.y", "plant.u")
    return d


def part_tworate(t_end: float = T_END, rounds: int = 5) -> dict[str, Any]:
    """``rounds`` interleaved runs of both diagrams (compiled, warm): median wall times and
    the ratio two-rate / continuous."""
    out: dict[str, Any] = {"t_end": t_end, "dt": DT, "rounds": rounds, "limit": LIMIT,
                           "load_before": machine_load()}
    models = {k: two_rate(k == "two_rate").build() for k in ("two_rate", "continuous")}
    for m in models.values():
        bs.simulate(m, 1.0, solver="rk4", dt=DT, fast=True)  # compile, warm up
    walls: dict[str, list[float]] = {k: [] for k in models}
    for k in range(rounds):
        for name, m in models.items():
            t0 = time.perf_counter()
            r = bs.simulate(m, t_end, solver="rk4", dt=DT, log_dt=0.1, fast=True)
            walls[name].append(time.perf_counter() - t0)
            assert r.meta["fast_path"]["used"]
        log(f"tworate round {k + 1}: " + ", ".join(f"{n} {walls[n][-1]:.3f} s" for n in walls))
    for name in models:
        out[name] = {"wall_s": statistics.median(walls[name]), "runs": walls[name]}
    out["ratio_per_round"] = [a / b for a, b in zip(walls["two_rate"], walls["continuous"],
                                                    strict=True)]
    out["ratio"] = out["two_rate"]["wall_s"] / out["continuous"]["wall_s"]
    out["ok"] = out["ratio"] <= LIMIT
    out["load_after"] = machine_load()
    return out


def render(d: dict[str, Any]) -> list[str]:
    """The part's section of ``bench/RESULTS.md``."""
    return [f"Compiled RK4, dt = {d['dt']:g}, 0..{d['t_end']:g} s; median of {d['rounds']} "
            "interleaved rounds.", "",
            "| diagram | wall (median) | runs |", "|---|---|---|",
            f"| two rates (hold 0.01 s, controller 0.05 s offset 0.005 s) | "
            f"{d['two_rate']['wall_s']:.3f} s | "
            + ", ".join(f"{v:.3f}" for v in d["two_rate"]["runs"]) + " |",
            f"| the same loop without the discrete blocks | {d['continuous']['wall_s']:.3f} s | "
            + ", ".join(f"{v:.3f}" for v in d["continuous"]["runs"]) + " |", "",
            f"Ratio two-rate / continuous: {d['ratio']:.2f} (limit {d['limit']:g}: "
            f"{'met' if d['ok'] else 'NOT met'}), per round "
            + ", ".join(f"{v:.2f}" for v in d["ratio_per_round"]) + "."]


def main() -> int:
    """Run the part, print it, write ``bench/_out/tworate.json``."""
    res = part_tworate(float(sys.argv[1]) if len(sys.argv) > 1 else T_END)
    path = BENCH / "_out" / "tworate.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2) + "\n")
    print("\n".join(render(res)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
