"""The cost of a transport delay: the delay-differential loop x' = -x(t - 1) / 2 against the
same loop without the delay (x' = -x / 2), RK4 at dt = 1e-3.

The delay samples its input at every hit into a ring buffer (its discrete state) and is
read by cubic interpolation at every evaluation; each hit copies the buffer once. Two
periods: Ts = dt (1,004 slots, a hit every step) and Ts = 10 dt (104 slots). Compiled over
100 s (100,000 steps), plain over 10 s. Prints one line per case with the wall time of a
warm run (best of three) and its ratio to the loop without delay on the same path.

    python -m bench.delay_bench
"""

from __future__ import annotations

import os
import platform
import time

import blocksim as bs
from blocksim.library import Gain, Integrator, TransportDelay


def loop(Ts: float | None) -> bs.CompiledModel:
    """x' = -x(t - 1) / 2 (history 1), or x' = -x / 2 when ``Ts`` is ``None``."""
    d = bs.Diagram("delay_loop" if Ts else "plain_loop")
    d.add("x", Integrator(1.0))
    d.add("k", Gain(-0.5))
    if Ts is None:
        d.connect("x.y -> k.u")
    else:
        d.add("lag", TransportDelay(1.0, Ts=Ts, initial=1.0))
        d.connect("x.y -> lag.u")
        d.connect("lag.y -> k.u")
    d.connect("k.y -> x.u")
    return d.build()


def best(model: bs.CompiledModel, t_end: float, fast: bool) -> float:
    """The best wall time of three warm runs (a first run compiles or generates)."""
    kw = {"solver": "rk4", "dt": 1e-3, "log_dt": 0.1, "fast": fast}
    bs.simulate(model, min(t_end, 1.0), **kw)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        bs.simulate(model, t_end, **kw)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    """Print the table."""
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"load {os.getloadavg()[0]:.2f}")
    for fast, t_end in ((True, 100.0), (False, 10.0)):
        path = "compiled" if fast else "plain"
        base = best(loop(None), t_end, fast)
        print(f"{path:8s} {t_end:5.0f} s  no delay        {base:8.3f} s")
        for Ts in (1e-3, 1e-2):
            w = best(loop(Ts), t_end, fast)
            print(f"{path:8s} {t_end:5.0f} s  delay Ts={Ts:<6g} {w:8.3f} s  "
                  f"{w / base:6.2f}x the loop without delay")


if __name__ == "__main__":
    main()
