"""A short first run, as a new user starts one: ``blocksim run FILE --t-end 0.05`` with empty
compile caches, by default (``"auto"``) and with ``--fast``.

``python -m bench.parts.short_run`` (from the repository root) runs each case in a fresh
interpreter with ``BLOCKSIM_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` in a new temporary folder
and prints its wall time, the path it took (the line ``blocksim run`` prints: ``plain path:
short run, compiled module not cached; ...`` or ``fast path (compiled and cached in ...)``)
and the machine's load. By default no case may wait for a compile (the target of the hardening
stress mode: no command past 30 s); ``--fast`` shows what the wait would be. ``--json``
prints the rows as JSON.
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

#: (diagram, extra arguments): the AHV main job (three runs), one AHV run, a small diagram.
CASES = (
    ("diagrams/fig1_ahv_dsc_ndo.toml", ()),
    ("diagrams/fig1_ahv_dsc_ndo.toml", ("--no-runner",)),
    ("diagrams/example_servo.toml", ()),
)


def run_case(diagram: str, extra: tuple[str, ...], flag: str | None) -> dict:
    """One ``blocksim run`` with empty caches; its wall time and path line."""
    with tempfile.TemporaryDirectory(prefix="blocksim-short-run-") as tmp:
        env = dict(os.environ, BLOCKSIM_CACHE_DIR=str(Path(tmp) / "bs"),
                   NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        env.pop("BLOCKSIM_FAST", None)
        cmd = [sys.executable, "-m", "blocksim", "run", diagram, "--t-end", "0.05", "--out",
               str(Path(tmp) / "out"), "--progress", "never", *extra, *([flag] if flag else [])]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    paths = [ln.strip() for ln in proc.stdout.splitlines()
             if ln.strip().startswith(("plain path:", "fast path ("))]
    return {"diagram": diagram, "args": [*extra, *([flag] if flag else [])], "wall_s": wall,
            "exit": proc.returncode, "path": paths[0] if paths else None}


def main(argv: list[str]) -> None:
    rows = []
    for flag in (None, "--fast"):
        for diagram, extra in CASES:
            row = run_case(diagram, extra, flag)
            rows.append(row)
            if "--json" not in argv:
                print(f"{diagram:34s} {' '.join(row['args']):22s} exit {row['exit']} "
                      f"{row['wall_s']:6.1f} s  {(row['path'] or '(runner: no path line)')[:90]}",
                      flush=True)
    load = os.getloadavg()
    if "--json" in argv:
        print(json.dumps({"rows": rows, "load": load}))
    else:
        print(f"load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}, {os.cpu_count()} cores")


if __name__ == "__main__":
    main(sys.argv[1:])
