"""Part (g) of the suite: wall time of ``blocksim check`` on the 2,000-block chain.

The requirement (tracker #12): ``blocksim check`` of the 2,000-block chain of part (c)
(``chain_toml(2000)``) takes **under 5 s wall**, interpreter start-up and imports included.
Each run is the whole command in a fresh subprocess, so the imports it pays are the ones a
user pays. Chains of 500, 1,000, 2,000 and 4,000 blocks show how the time grows (it should
grow about linearly with the blocks); the import share is measured by ``check`` of a
three-block diagram.

Run alone: ``python bench/run_all.py --only check`` (about a minute on 2 cores), or
``python -m bench.parts.check_time`` for the table on stdout.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.parts.common import ROOT, log, machine_load
from bench.parts.scaling import chain_toml

#: The requirement: ``blocksim check`` of the 2,000-block chain, wall seconds.
REQUIRED_S = 5.0
REQUIRED_BLOCKS = 2000
SIZES = (500, 1000, 2000, 4000)
SMALL = """\
wires = ["c.y -> g.u", "g.y -> i.u"]

[blocks.c]
type = "Constant"
value = 1.0

[blocks.g]
type = "Gain"
k = 2.0

[blocks.i]
type = "Integrator"
"""


def check_wall(path: Path) -> float:
    """Wall seconds of ``python -m blocksim check path`` in a fresh subprocess (exit 0)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "blocksim", "check", str(path)], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"blocksim check {path.name} exited {proc.returncode}: "
                           f"{proc.stderr.strip()[-500:]}")
    return wall


def part_check(sizes: tuple[int, ...] = SIZES, runs: int = 3) -> dict[str, Any]:
    """Median wall time of ``blocksim check`` over ``runs`` runs per chain size and of a
    three-block diagram (start-up and imports), with the requirement's verdict."""
    load_before = machine_load()
    res: dict[str, Any] = {"load_before": load_before, "required_s": REQUIRED_S,
                           "required_blocks": REQUIRED_BLOCKS, "runs": runs, "sizes": {}}
    with tempfile.TemporaryDirectory(prefix="bench-check-") as tmp:
        small = Path(tmp) / "small.toml"
        small.write_text(SMALL)
        walls = [check_wall(small) for _ in range(runs)]
        res["small"] = {"wall_s": statistics.median(walls), "runs": walls}
        log(f"check: 3 blocks {statistics.median(walls):.2f} s")
        for n in sizes:
            path = Path(tmp) / f"chain{n}.toml"
            path.write_text(chain_toml(n))
            walls = [check_wall(path) for _ in range(runs)]
            res["sizes"][str(n)] = {"wall_s": statistics.median(walls), "runs": walls}
            log(f"check: {n} blocks {statistics.median(walls):.2f} s")
    req = res["sizes"].get(str(REQUIRED_BLOCKS))
    res["meets_requirement"] = bool(req and req["wall_s"] < REQUIRED_S)
    res["load_after"] = machine_load()
    res["status"] = "ok"
    return res


def render(d: dict[str, Any]) -> list[str]:
    """Part (g) as Markdown lines."""
    out = [f"Requirement: `blocksim check` of the {d['required_blocks']}-block chain "
           f"(part (c)'s `chain_toml`) in under {d['required_s']:g} s wall, the whole command "
           f"in a fresh subprocess. Median of {d['runs']} runs; load (1, 5, 15 min) "
           f"{d.get('load_before')} before, {d.get('load_after')} after.", "",
           "| diagram | wall (median) | runs |", "|---|---|---|",
           f"| 3 blocks (start-up and imports) | {d['small']['wall_s']:.2f} s | "
           + ", ".join(f"{w:.2f}" for w in d["small"]["runs"]) + " |"]
    for n, e in d["sizes"].items():
        out.append(f"| chain of {n} blocks | {e['wall_s']:.2f} s | "
                   + ", ".join(f"{w:.2f}" for w in e["runs"]) + " |")
    out += ["", "Requirement met." if d["meets_requirement"] else
            "**Requirement not met** on this run (see the load above)."]
    return out


if __name__ == "__main__":
    result = part_check()
    print("\n".join(render(result)))
    print(json.dumps({"meets_requirement": result["meets_requirement"]}))
