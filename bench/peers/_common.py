"""What every peer script shares: the command line, timing, accuracy and the JSON it prints.

A peer script builds the td-ndo loop from its engine's own blocks and exposes
``run(method, t_end) -> (t, y1, n_rhs)``; :func:`main` times it (building the diagram is part
of the run, as it is for blocksim loading its TOML file) and prints one JSON object on the
last line of stdout:

``{"engine", "version", "method", "t_end", "runs": [wall seconds...], "wall_s" (median),
"n_rhs", "max_err_y1", "y1_end", "samples", "notes"}``

Run by ``bench/run_all.py`` with the peers' interpreter (``bench/.venv-peers/bin/python``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # for bench.tdndo (numpy and scipy only)

from bench import tdndo  # noqa: E402  (re-exported for the peer scripts)

#: ``run(method, t_end)`` returns the logged times, y1 there, and the RHS-evaluation count
#: (None where the engine does not count them).
__all__ = ["RunFn", "main", "tdndo"]

RunFn = Callable[[str, float], tuple[np.ndarray, np.ndarray, int | None]]


def main(engine: str, version: str, run: RunFn, notes: str = "",
         argv: list[str] | None = None) -> int:
    """Parse ``--method {rk4,adaptive} --t-end T --repeats N``, run, print the JSON line."""
    ap = argparse.ArgumentParser(description=f"td-ndo loop in {engine}")
    ap.add_argument("--method", choices=("rk4", "adaptive"), default="rk4")
    ap.add_argument("--t-end", type=float, default=tdndo.T_END)
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs; the median wall time is reported")
    args = ap.parse_args(argv)

    ref = tdndo.reference(args.t_end)
    walls: list[float] = []
    t = y1 = None
    n_rhs: int | None = None
    for _ in range(max(1, args.repeats)):
        t0 = time.perf_counter()
        t, y1, n_rhs = run(args.method, args.t_end)
        walls.append(time.perf_counter() - t0)
    assert t is not None and y1 is not None
    out = {
        "engine": engine, "version": version, "method": args.method, "t_end": args.t_end,
        "runs": walls, "wall_s": statistics.median(walls), "n_rhs": n_rhs,
        "max_err_y1": ref.error(t, y1), "y1_end": float(np.asarray(y1)[-1]),
        "samples": int(np.asarray(t).size), "notes": notes,
    }
    print(json.dumps(out))
    return 0
