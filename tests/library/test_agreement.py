"""Every block of the catalogue: the plain path equals the compiled path to 1e-12.

All built-in types go into one diagram (one numba compile, which costs seconds), each input
driven by its own sine of seeded random amplitude, frequency, phase and bias.
"""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.files import registry
from blocksim.library import Mux, Sine

from ._examples import EXAMPLES

RTOL = 1e-12


def builtin_types() -> list[str]:
    return [n for n, bt in registry.block_types().items() if bt.origin == "blocksim"]


def test_every_type_has_an_example():
    missing = sorted(set(builtin_types()) - set(EXAMPLES))
    assert not missing, f"add an example to tests/library/_examples.py for: {missing}"


def catalogue_diagram(folder, seed: int = 7, types: list[str] | None = None) -> bs.Diagram:
    """Every example block (or those of ``types``), its inputs driven by random sines
    (vectors through a Mux)."""
    rng = np.random.default_rng(seed)
    d = bs.Diagram("catalogue")
    k = 0

    def source() -> str:
        nonlocal k
        k += 1
        d.add(f"s{k}", Sine(rng.uniform(0.5, 2.0), rng.uniform(0.5, 6.0),
                            rng.uniform(0, 6.3), rng.uniform(-0.5, 0.5)))
        return f"s{k}.y"

    for name in builtin_types() if types is None else types:
        block = EXAMPLES[name](folder)
        d.add(name, block)
        for pname, port in block.input_ports.items():
            if name == "Product" and pname == "u2":  # a divisor away from zero
                d.add("div", Sine(0.5, 1.3, 0.0, 2.0))
                d.connect(f"div.y -> {name}.{pname}")
            elif port.size == 1:
                d.connect(f"{source()} -> {name}.{pname}")
            else:
                m = f"mux_{name}_{pname}"
                d.add(m, Mux([1] * port.size))
                for j in range(port.size):
                    d.connect(f"{source()} -> {m}.u{j + 1}")
                d.connect(f"{m}.y -> {name}.{pname}")
    return d


@pytest.mark.parametrize("solver", ["rk4"])
def test_plain_equals_compiled_for_every_block(tmp_path, fast_cache_dir, solver):
    pytest.importorskip("numba")
    model = catalogue_diagram(tmp_path).build()
    kw = {"solver": solver, "dt": 1e-3, "log_dt": 1e-2}
    fast = bs.simulate(model, 2.0, fast=True, **kw)
    plain = bs.simulate(model, 2.0, fast=False, **kw)
    assert fast.meta["fast_path"]["used"] is True
    assert plain.meta["fast_path"]["used"] is False
    np.testing.assert_array_equal(fast.t, plain.t)
    scale = np.maximum(np.max(np.abs(plain.X), axis=0), 1e-300)
    np.testing.assert_allclose(fast.X / scale, plain.X / scale, rtol=0, atol=RTOL)
    names = {n.split(".")[0] for n in plain.signals}
    assert set(builtin_types()) <= names  # every block's outputs were compared
    for name in plain.signals:
        a, b = fast[name], plain[name]
        s = max(float(np.max(np.abs(b))), 1e-300)
        np.testing.assert_allclose(a / s, b / s, rtol=0, atol=RTOL, err_msg=name)


def continuous_types(folder) -> list[str]:
    """The built-in types whose examples have neither a sample time nor zero-crossing guards
    (a batch of hybrid blocks is tested with the hybrid engine, tests/hybrid)."""
    out = []
    for name in builtin_types():
        b = EXAMPLES[name](folder)
        if getattr(b, "n_guards", 0) == 0 and getattr(b, "sample_time", None) == getattr(
                bs.Block, "sample_time", None):
            out.append(name)
    return out


def test_batch_equals_one_by_one_for_every_continuous_block(tmp_path):
    from blocksim.run.batch import simulate_batch

    types = continuous_types(tmp_path)
    assert {"LookupTable2D", "PID", "DeadZone", "RateLimiter", "Pulse"} <= set(types)
    model = catalogue_diagram(tmp_path, types=types).build()
    variants = [{"PID.kp": 1.0 + k, "LookupTable2D.values": np.full((3, 4), 0.5 * k),
                 "DeadZone.upper": 0.2 + 0.3 * k} for k in range(3)]
    kw = {"solver": "rk4", "dt": 1e-2, "log_dt": 1e-2, "fast": False}
    batch = simulate_batch(model, 0.2, params=variants, min_batch=1, **kw)
    assert batch.meta["path"] == "plain-batched" and batch.meta["failed"] == 0
    assert not {"DeadZone", "MinMax", "Sign"} & set(batch.meta["looped"])  # their batch forms
    for k, params in enumerate(variants):
        one = bs.simulate(model, 0.2, params=params, **kw)
        for name in one.signals:
            np.testing.assert_array_equal(batch.results[k][name], one[name], err_msg=name)
