"""diagrams/examples/van_der_pol.toml: the stiff example runs on the compiled Radau loop and
gives the plain path's numbers bit for bit; squares in expressions are the same on both
paths."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import blocksim as bs
from blocksim.expr import power
from blocksim.files import DiagramFile

VDP = Path(__file__).resolve().parents[2] / "diagrams" / "examples" / "van_der_pol.toml"


def test_the_stiff_example_runs_compiled_radau_with_the_plain_numbers():
    pytest.importorskip("numba")
    spec = DiagramFile.read(VDP)
    model = spec.build()
    s = spec.solver_settings()
    kw = dict(solver=s.solver, rtol=s.rtol, atol=s.atol, log_dt=s.log_dt)
    fast = bs.simulate(model, s.t_end, fast=True, **kw)
    plain = bs.simulate(model, s.t_end, fast=False, **kw)
    assert fast.meta["fast_path"]["loop"] == "radau"
    assert fast.meta["n_rhs"] == plain.meta["n_rhs"]
    assert fast.X.tobytes() == plain.X.tobytes() and fast.Y.tobytes() == plain.Y.tobytes()
    # the relaxation oscillation: x1 jumps between the branches near +-2 (period ~1614 s)
    x1 = fast["x1.y"]
    assert x1.max() == pytest.approx(2.0, abs=0.02) and x1.min() == pytest.approx(-2.0, abs=0.02)
    crossings = np.flatnonzero(np.diff(np.sign(x1)) != 0)
    assert len(crossings) == 3  # 3000 s: down (~807 s), up (~1614 s), down (~2421 s)
    assert fast.t[crossings[0]] == pytest.approx(807, abs=15)


def test_a_square_is_the_product_on_every_path():
    # the C library's pow(a, 2.0) is 1 ulp off for about one argument in a thousand; the
    # compiled path and numpy's array power compute a * a
    rng = np.random.default_rng(7)
    xs = rng.uniform(-3.0, 3.0, 20_000)
    assert all(power(float(x), 2.0) == float(x) * float(x) for x in xs)
    assert np.array_equal(np.power(xs, 2.0), xs * xs)
    assert power(-0.0, 2.0) == 0.0 and math.copysign(1.0, power(-0.0, 2.0)) == 1.0
    assert power(1e200, 2.0) == math.inf and math.isnan(power(math.nan, 2.0))
