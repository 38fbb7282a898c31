"""The shared integration loops: one compiled loop for every diagram, calling its functions by
address; the cheap "is it cached?" test a run's path policy asks before compiling."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("numba")

import blocksim as bs  # noqa: E402
from blocksim.backends.numba import codegen, loops  # noqa: E402
from blocksim.backends.numba.plan import module_cached  # noqa: E402
from blocksim.library import Gain, Integrator, Sum  # noqa: E402

RK4 = {"solver": "rk4", "dt": 1e-3, "log_dt": 0.1}


def ring(n: int) -> bs.CompiledModel:
    """``n`` integrators in a ring through gains: a structure no other test compiles."""
    d = bs.Diagram(f"ring{n}")
    for i in range(n):
        d.add(f"x{i}", Integrator(x0=1.0 + i))
        d.add(f"k{i}", Gain(-0.5 - 0.1 * i))
    d.add("s", Sum("++"))
    for i in range(n):
        d.connect(f"x{i}.y", f"k{i}.u")
        d.connect(f"k{i}.y", f"x{(i + 1) % n}.u")
    d.connect_all(["x0.y -> s.u1", "x1.y -> s.u2"])
    return bs.compile_diagram(d)


def test_the_loop_is_shared_and_gives_the_plain_numbers(monkeypatch, tmp_path):
    # A fresh cache: the module is not cached until the first run builds it; the loop is
    # the one every fixed-step diagram of this process runs, bound to this module (a
    # right-hand side too large to inline, as here with the limit at 0).
    monkeypatch.setenv("BLOCKSIM_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(codegen, "INLINE_RHS_LINES", 0)
    m = ring(3)
    assert f"def {loops.LOCAL_LOOP}(" not in codegen.generate(m.plan, m.name).source
    assert module_cached(m.plan, m.name, "rk4") is False
    fast = bs.simulate(m, 0.5, fast=True, **RK4)
    assert fast.meta["fast_path"]["loop_cache"] in {"hit", "miss", "ahead", "memory"}
    assert module_cached(m.plan, m.name, "rk4") is True
    assert module_cached(m.plan, m.name) is True
    plain = bs.simulate(m, 0.5, fast=False, **RK4)
    np.testing.assert_array_equal(fast.X, plain.X)
    np.testing.assert_array_equal(fast.Y, plain.Y)
    name = loops.loop_name(False, False)
    shared, how = loops.prepare(name, loops.signature_of(name))
    assert how == "memory" and m.fast_plan().prepare_loop().func is shared
    fp = m.fast_plan()
    assert fp.addresses[loops.F_RHS] == loops.addresses(fp.module.evaluate)[loops.F_OUTPUTS]
    # the entry points of their own, for numba code that calls them, give the same numbers
    x, dx1, dx2 = fast.X[3].copy(), np.empty(3), np.empty(3)
    P, W = m.P.copy(), np.zeros(fp.n_work)
    fp.module.rhs(0.2, x, dx1, P, W)
    fp.module.evaluate(0.2, x, dx2, P, W, 0)
    np.testing.assert_array_equal(dx1, dx2)
    assert loops.is_cached(name)


def test_a_small_rhs_gets_the_modules_own_loop_with_it_inlined(monkeypatch, tmp_path):
    monkeypatch.setenv("BLOCKSIM_CACHE_DIR", str(tmp_path))
    m = ring(2)
    fp = m.fast_plan()
    assert "forceinline=True" in fp.source and f"def {loops.LOCAL_LOOP}(" in fp.source
    assert module_cached(m.plan, m.name, "rk4") is False  # its own loop: not compiled yet
    fast = bs.simulate(m, 0.5, fast=True, **RK4)
    assert fp.prepare_loop().func is getattr(fp.module, loops.LOCAL_LOOP)
    assert module_cached(m.plan, m.name, "rk4") is True
    plain = bs.simulate(m, 0.5, fast=False, **RK4)
    np.testing.assert_array_equal(fast.X, plain.X)
    np.testing.assert_array_equal(fast.Y, plain.Y)


def test_a_plan_too_large_or_not_compilable_cannot_be_told_cached(monkeypatch):
    monkeypatch.setenv("BLOCKSIM_FAST_MAX_CALLS", "2")
    m = ring(3)
    assert module_cached(m.plan, m.name, "rk4") is None


def test_no_worker_for_a_loop_already_compiled_or_when_turned_off(monkeypatch):
    name = loops.loop_name(False, False)
    loops.prepare(name, loops.signature_of(name))
    assert loops.compile_ahead([name]) == []
    monkeypatch.setenv("BLOCKSIM_COMPILE_AHEAD", "0")
    assert loops.compile_ahead(["rk45", "integrate_hybrid"]) == []


def test_each_loop_has_the_signature_its_callers_use():
    assert loops.signature_of("rk45") == loops.SIG_RK45_LOOP
    assert loops.signature_of("integrate_hybrid_guards") == loops.loop_signature(True, True)
    assert loops.signature_of("integrate_guards") == loops.loop_signature(False, True)
    assert loops.needed(False, False, "RK45") == ["rk45"]
    assert loops.needed(True, True, "rk4") == ["integrate_hybrid_guards"]
    assert loops.needed(False, True, "RK45") == []  # events: scipy's stepped solver
    assert loops.needed(False, False, "LSODA") == []
