"""The compiled plan: generated right-hand side vs the interpreted evaluation, parameters."""

from __future__ import annotations

import re

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.library import (
    LTI,
    Clock,
    Constant,
    Demux,
    Expression,
    Gain,
    Integrator,
    Mux,
    Product,
    Saturation,
    Sum,
)

from ._builders import decay_diagram


def random_diagram(seed: int, n_static: int = 25) -> bs.Diagram:
    """A random acyclic-by-construction diagram of library blocks with state feedback.

    Sources are Integrator and strictly proper LTI outputs (state only), a Clock and a
    Constant; each static block draws its inputs from any signal made before it, so there is
    no algebraic loop; finally every stateful block's input is wired from any scalar signal,
    which closes feedback loops through states.
    """
    rng = np.random.default_rng(seed)
    d = bs.Diagram(f"random{seed}")
    scalars: list[str] = []  # scalar signals available so far
    vectors: list[str] = []  # size-2 vector signals
    stateful: list[str] = []
    for k in range(4):
        d.add(f"int{k}", Integrator(x0=float(rng.normal())))
        scalars.append(f"int{k}.y")
        stateful.append(f"int{k}.u")
    for k in range(2):
        den = [1.0, *rng.uniform(0.5, 3.0, size=2)]
        d.add(f"lti{k}", LTI(control.tf([rng.uniform(0.5, 2.0)], den), x0=rng.normal(size=2)))
        scalars.append(f"lti{k}.y")
        stateful.append(f"lti{k}.u")
    d.add("clk", Clock())
    d.add("c", Constant(float(rng.normal())))
    scalars += ["clk.y", "c.y"]

    def pick() -> str:
        return scalars[int(rng.integers(len(scalars)))]

    for k in range(n_static):
        kind = int(rng.integers(8))
        name = f"b{k}"
        if kind == 0:
            d.add(name, Gain(float(rng.normal())))
            d.connect(pick(), f"{name}.u")
            scalars.append(f"{name}.y")
        elif kind == 1:
            d.add(name, Sum("+-+"))
            for j in range(3):
                d.connect(pick(), f"{name}.u{j + 1}")
            scalars.append(f"{name}.y")
        elif kind == 2:
            d.add(name, Saturation(-0.5, 0.7))
            d.connect(pick(), f"{name}.u")
            scalars.append(f"{name}.y")
        elif kind == 3:
            d.add(name, Expression("a*sin(u) + cos(b*t)*tanh(v)", inputs={"u": 1, "v": 1},
                                   params={"a": float(rng.normal()), "b": 0.3}))
            d.connect(pick(), f"{name}.u")
            d.connect(pick(), f"{name}.v")
            scalars.append(f"{name}.y")
        elif kind == 4:
            d.add(name, Product("**"))
            d.connect(pick(), f"{name}.u1")
            d.connect(pick(), f"{name}.u2")
            scalars.append(f"{name}.y")
        elif kind == 5:
            d.add(name, Mux([1, 1]))
            d.connect(pick(), f"{name}.u1")
            d.connect(pick(), f"{name}.u2")
            vectors.append(f"{name}.y")
        elif kind == 6 and vectors:
            d.add(name, Gain(rng.normal(size=(2, 2))))
            d.connect(vectors[int(rng.integers(len(vectors)))], f"{name}.u")
            vectors.append(f"{name}.y")
        elif kind == 7 and vectors:
            d.add(name, Demux([1, 1]))
            d.connect(vectors[int(rng.integers(len(vectors)))], f"{name}.u")
            scalars += [f"{name}.y1", f"{name}.y2"]
        else:  # a proper LTI with direct feedthrough, as a static-ish block
            d.add(name, LTI(control.tf([1.0, 2.0], [1.0, 1.5]), x0=[float(rng.normal())]))
            d.connect(pick(), f"{name}.u")
            scalars.append(f"{name}.y")
    for dst in stateful:
        # Pick from the static blocks' outputs when possible: feedback through the states.
        d.connect(scalars[int(rng.integers(len(scalars) // 2, len(scalars)))], dst)
    return d


@pytest.mark.parametrize("seed", range(6))
def test_generated_rhs_agrees_with_interpreted_evaluation(seed):
    model = random_diagram(seed).build()
    assert model.n_states >= 8
    rng = np.random.default_rng(100 + seed)
    for _ in range(5):
        t = float(rng.uniform(0.0, 10.0))
        X = rng.normal(size=model.n_states)
        Y_ref, dX_ref = model.evaluate(t, X)
        np.testing.assert_allclose(model.rhs(t, X), dX_ref, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(model.outputs(t, X).copy(), Y_ref, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("seed", range(3))
def test_random_diagram_simulates_the_same_with_rk4_and_dop853(seed):
    # A consistency check of the whole path on a non-trivial diagram.
    model = random_diagram(seed).build()
    kw = {"log_dt": 0.05}
    a = bs.simulate(model, 1.0, solver="rk4", dt=1e-3, **kw)
    b = bs.simulate(model, 1.0, solver="DOP853", rtol=1e-11, atol=1e-12, **kw)
    np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-7)


def test_per_step_code_has_no_lookups_or_attribute_access():
    model = random_diagram(0).build()
    src = model.source_code
    body = src[src.index("def rhs"):].splitlines()[1:]
    assert len(body) > 10
    for line in body:
        assert not re.search(r"[A-Za-z_]\w*\.[A-Za-z_]", line), line  # no attribute access
        assert "'" not in line and '"' not in line, line  # no dictionary look-up by name


def test_parameters_change_in_place_without_rebuild():
    model = decay_diagram().build()
    X = np.array([2.0])
    assert model.rhs(0.0, X)[0] == -2.0
    model.set_param("k.k", -3.0)
    assert model.rhs(0.0, X)[0] == -6.0
    assert model.get_param("k.k") == -3.0
    # A run with its own parameters leaves the model's as they were.
    r = bs.simulate(model, 1.0, params={"k.k": -0.5})
    assert r["x.y"][-1] == pytest.approx(np.exp(-0.5), abs=1e-12)
    assert model.get_param("k.k") == -3.0
    with pytest.raises(bs.DiagramError, match="has shape"):
        model.set_param("k.k", [1.0, 2.0])


def test_initial_state_overrides():
    model = decay_diagram().build()
    r = bs.simulate(model, 1.0, x0={"x": [3.0]})
    assert r["x.y"][0] == 3.0 and r["x.y"][-1] == pytest.approx(3.0 * np.exp(-1.0), abs=1e-11)
    r = bs.simulate(model, 1.0, x0=np.array([-1.0]))
    assert r["x.y"][-1] == pytest.approx(-np.exp(-1.0), abs=1e-11)
    with pytest.raises(bs.DiagramError, match="x0 has 2 elements"):
        bs.simulate(model, 1.0, x0=np.array([1.0, 2.0]))


@pytest.mark.parametrize("full", [[-1.0], (-1.0,), np.array([-1.0])])
def test_a_full_initial_state_may_be_a_list_or_tuple(full):
    r = bs.simulate(decay_diagram().build(), 1.0, x0=full)
    assert r["x.y"][-1] == pytest.approx(-np.exp(-1.0), abs=1e-11)


@pytest.mark.parametrize(("x0", "message"), [
    ([1.0, 2.0], "x0 has 2 elements, the model has 1 states"),
    ("1.0", "x0 must be a vector of 1 numbers or a mapping"),
    (object(), "x0 must be numbers, got object"),
    ([["a"]], "x0 must be numbers, got list"),
    ({"x": "abc"}, "x0 of block 'x' must be numbers, got the text 'abc'"),
    ({"x": [[1.0], [2.0, 3.0]]}, "x0 of block 'x' must be numbers, got list"),
])
def test_a_bad_initial_state_is_refused_naming_the_model(x0, message):
    # a list, a text or an object where the state goes raised AttributeError or ValueError
    with pytest.raises(bs.DiagramError, match="decay.*" + message.replace("(", r"\(")):
        bs.simulate(decay_diagram().build(), 1.0, x0=x0)


def test_outputs_no_state_needs_are_logged_correctly():
    # 'mon' reads a state but feeds nothing: it is left out of the right-hand side and
    # computed only for logged samples; its values must still be right.
    d = decay_diagram()
    d.add("mon", Expression("2*u + t", inputs={"u": 1}))
    d.connect("x.y -> mon.u")
    model = d.build()
    assert [model.leaves[c.leaf] for c in model.pruned_calls] == ["mon"]
    r = bs.simulate(model, 1.0, solver="rk4", dt=1e-3, log_dt=0.1)
    np.testing.assert_allclose(r["mon.y"], 2.0 * np.exp(-r.t) + r.t, atol=1e-11)
