"""The disk cache: compiled once, found by later processes, keyed by what the code depends on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("numba")

import blocksim as bs  # noqa: E402
from blocksim.library import Expression, Integrator, Step  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

# Builds a small loop's plan and runs it; prints what the plan says about the cache.
BUILD = """
import json, sys
import blocksim as bs
from blocksim.library import Gain, Integrator
d = bs.Diagram("decay")
d.add("x", Integrator(x0=1.0))
d.add("k", Gain(-1.0))
d.connect_all(["x.y -> k.u", "k.y -> x.u"])
r = bs.simulate(d, 1.0, dt=1e-3, fast=True)
fp = r.meta["fast_path"]
print(json.dumps({"cache": fp["cache"], "loop_cache": fp["loop_cache"], "file": fp["file"],
                  "x1": float(r["x.y"][-1])}))
"""


def run_build(cache_dir: Path) -> subprocess.Popen:
    env = {**os.environ, "BLOCKSIM_CACHE_DIR": str(cache_dir), "PYTHONPATH": str(ROOT)}
    env.pop("NUMBA_CACHE_DIR", None)  # numba's cache files beside the module, as checked below
    return subprocess.Popen([sys.executable, "-c", BUILD], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def result_of(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def test_a_second_process_loads_the_compiled_module_from_disk(tmp_path):
    # Two processes compile the same plan at the same time into an empty cache: both get a
    # complete module (files are created atomically); a third finds numba's cached code.
    first = [run_build(tmp_path), run_build(tmp_path)]
    cold = [result_of(p) for p in first]
    assert {c["cache"] for c in cold} <= {"miss", "hit"}
    assert cold[0]["file"] == cold[1]["file"]
    warm = result_of(run_build(tmp_path))
    assert warm["cache"] == "hit" and warm["loop_cache"] == "hit"
    assert warm["x1"] == cold[0]["x1"] == pytest.approx(0.36787944117, abs=1e-10)
    module = Path(warm["file"])
    assert module.parent == tmp_path / "fast"
    assert list((module.parent / "__pycache__").glob(f"{module.stem}.evaluate-*.nbi"))
    assert not list(module.parent.glob("*.tmp"))  # no temporary files left behind


def test_importing_blocksim_and_ahv_blocks_does_not_import_numba():
    code = ("import sys, blocksim, blocksim.backends.numba, ahv_blocks.registry\n"
            "ahv_blocks.registry.register()\n"
            "import ahv_blocks.plant\n"
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def expression_loop(expr: str, gain: float) -> bs.CompiledModel:
    d = bs.Diagram("keyed")
    d.add("c", Step(t_step=0.0, final=1.0))
    d.add("e", Expression(expr, inputs={"u": 1}, params={"g": gain}))
    d.add("i", Integrator())
    d.connect_all(["c.y -> e.u", "e.y -> i.u"])
    return d.build()


def test_the_key_follows_the_kernels_code_not_the_parameter_values():
    a = expression_loop("g*u", 2.0).fast_plan()
    model_b = expression_loop("g*u", 5.0)
    b = model_b.fast_plan()  # parameters are passed at run time
    c = expression_loop("g*u + 1.0", 2.0).fast_plan()  # different kernel code
    assert a.info["file"] == b.info["file"] and b.info["cache"] == "memory"
    assert c.info["file"] != a.info["file"]
    r = bs.simulate(model_b, 1.0, dt=1e-2, fast=True)
    assert r["i.y"][-1] == pytest.approx(5.0, rel=1e-12)


def test_a_renamed_diagram_reuses_the_compiled_module():
    # The module's source (and so its cache key) does not carry the diagram's name: renaming
    # or copying a diagram must not cost a new compilation.
    from blocksim.backends.numba.codegen import generate
    from blocksim.library import Gain

    def decay(name: str):
        d = bs.Diagram(name)
        d.add("x", Integrator(x0=1.0))
        d.add("k", Gain(-1.0))
        d.connect_all(["x.y -> k.u", "k.y -> x.u"])
        return d.build()

    a, b = decay("decay"), decay("out/../renamed")
    assert generate(a.plan, a.name).source == generate(b.plan, b.name).source
