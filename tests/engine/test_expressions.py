"""Expressions: logic, chained comparisons, indexing, interp, vector inputs on the fast path.

The compiled tests share one compiled module per diagram (module fixtures); the disk cache
makes them cheap after the first run on a machine.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import blocksim as bs
from blocksim.expr import ExpressionError, element_at, interp_table
from blocksim.files import DiagramFile, loads_diagram
from blocksim.library import Constant, Expression, Function, Integrator
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.testing import check_block

ROOT = Path(__file__).resolve().parents[2]
BICYCLE = ROOT / "diagrams" / "examples" / "bicycle.toml"


def value(block: Expression, t: float = 0.0, u=(), p=None) -> tuple[float, ...]:
    """The block's kernel at ``t`` with flat inputs ``u`` (lists, as on the plain path)."""
    p = list(block.param_vector()) if p is None else list(p)
    return block.output_function()(t, [], list(u), p)


# -- logic ------------------------------------------------------------------------------------
LOGIC = [
    ("a < b < c", lambda a, b, c: a < b < c),
    ("a <= b == c != a", lambda a, b, c: a <= b == c != a),
    ("a > 0 and b > 0", lambda a, b, c: a > 0 and b > 0),
    ("a > 0 or b > 0 and c > 0", lambda a, b, c: a > 0 or (b > 0 and c > 0)),
    ("not a", lambda a, b, c: not a),
    ("not (a < b) or not c", lambda a, b, c: not (a < b) or not c),
    ("a and b and c", lambda a, b, c: bool(a and b and c)),
    ("(a or b) + 2*(not c)", lambda a, b, c: bool(a or b) + 2 * (not c)),
    ("1 if a < b < c else -1", lambda a, b, c: 1 if a < b < c else -1),
]
POINTS = [(0.0, 0.0, 0.0), (1.0, 2.0, 3.0), (-1.0, 2.0, 2.0), (2.0, 2.0, 0.0),
          (math.nan, 1.0, 0.0), (0.0, -3.0, math.inf)]


@pytest.mark.parametrize("text, reference", LOGIC, ids=[e for e, _ in LOGIC])
def test_logic_and_chained_comparisons_follow_python(text, reference):
    block = Expression(text, inputs={"a": 1, "b": 1, "c": 1})
    for a, b, c in POINTS:
        (y,) = value(block, u=[a, b, c])
        assert y == float(reference(a, b, c)), (text, a, b, c)
        assert isinstance(y, float)


def _logic(depth: int) -> st.SearchStrategy[tuple[str, str]]:
    """Pairs (expression, Python reference): the reference writes each truth value as a
    number (``and``/``or`` give 1.0 or 0.0 in an expression, not an operand)."""
    leaf = st.sampled_from(["a", "b", "c", "0", "1", "0.5", "a < b", "b <= c < a",
                            "a == b != c", "c > 0 > a"]).map(lambda x: (x, f"float({x})"))
    if depth == 0:
        return leaf
    sub = _logic(depth - 1)
    return st.one_of(
        leaf,
        st.builds(lambda x: (f"not ({x[0]})", f"float(not ({x[1]}))"), sub),
        st.builds(lambda x, y, op: (f"({x[0]}) {op} ({y[0]})",
                                    f"float(bool({x[1]}) {op} bool({y[1]}))"),
                  sub, sub, st.sampled_from(["and", "or"])),
        st.builds(lambda x, y, z: (f"({x[0]}) if ({y[0]}) else ({z[0]})",
                                   f"({x[1]}) if ({y[1]}) else ({z[1]})"), sub, sub, sub),
        st.builds(lambda x, y: (f"({x[0]}) < ({y[0]}) <= ({x[0]})",
                                f"float(({x[1]}) < ({y[1]}) <= ({x[1]}))"), sub, sub))


@settings(max_examples=60, derandomize=True, database=None, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(case=_logic(3))
def test_any_logic_expression_gives_pythons_truth_as_a_number(case):
    text, reference = case
    block = Expression(text, inputs={"a": 1, "b": 1, "c": 1})
    ref = compile(reference, "<reference>", "eval")  # the test's own reference, on floats
    env = {"__builtins__": {}, "float": float, "bool": bool}
    for a, b, c in POINTS:
        want = eval(ref, env, {"a": a, "b": b, "c": c})  # noqa: S307
        (y,) = value(block, u=[a, b, c])
        assert y == want or (math.isnan(y) and math.isnan(want)), (text, a, b, c)


def test_chained_comparison_evaluates_the_middle_once():
    block = Expression("0 < sin(t) < 1")
    assert "_f_sin" in block.body and block.body.count("_f_sin") == 1


# -- indexing -----------------------------------------------------------------------------------
def test_vector_parameters_and_inputs_are_indexed():
    block = Expression(["tab[0] + tab[-1]", "q[1] * k", "tab[q[0]]", "q[-3]"],
                       inputs={"q": 3}, params={"tab": [10.0, 20.0, 30.0], "k": 2.0})
    assert block.params["tab"].shape == (3,)
    assert value(block, u=[1.0, 4.0, 9.0]) == (40.0, 8.0, 20.0, 1.0)
    check_block(block)


@pytest.mark.parametrize("text, words", [
    ("tab[3]", "index 3 of 'tab' is out of range: it has 3 elements"),
    ("tab[-4]", "index -4 of 'tab' is out of range"),
    ("tab[99999999999999999999999]", "out of range"),
    ("q[2]", "index 2 of 'q' is out of range: it has 2 elements"),
    ("k[0]", "k[0] indexes 'k', which is a scalar"),
    ("k[t]", "k[...] indexes 'k', which is a scalar"),
    ("tab[1.0]", "the index 1.0 of 'tab' is not a whole number"),
    ("tab[0:2]", "a slice of 'tab'"),
    ("tab", "'tab' is a vector of 3 elements"),
    ("not q", "'q' is a vector of 2 elements"),
    ("sin(tab) + 1", "index it (tab[0])"),
    ("p[0]", "unknown name 'p'"),
])
def test_bad_indexing_is_refused_at_build_with_the_name(text, words):
    with pytest.raises(ExpressionError, match=None) as info:
        Expression(text, inputs={"q": 2}, params={"tab": [1.0, 2.0, 3.0], "k": 1.0})
    assert words in str(info.value), str(info.value)
    assert repr(text) in str(info.value)


def test_out_of_range_index_in_a_file_names_the_file_block_and_name():
    text = ('[blocks.f]\ntype = "Expression"\nexpr = "tab[5]"\n'
            'params = { tab = [1.0, 2.0] }\n')
    with pytest.raises(ExpressionError) as info:
        loads_diagram(text, source="d.toml")
    msg = str(info.value)
    assert "d.toml" in msg and "blocks.f" in msg and "index 5 of 'tab'" in msg, msg


@pytest.mark.parametrize("i, want", [
    (0.0, 1.0), (1.0, 2.0), (1.999, 2.0), (2.0, 3.0), (3.5, 4.0), (4.0, 4.0), (1e300, 4.0),
    (math.inf, 4.0), (-0.5, 1.0), (-1.0, 1.0), (-1e300, 1.0), (-math.inf, 1.0)])
def test_a_computed_index_rounds_down_and_clamps(i, want):
    block = Expression("tab[x]", inputs={"x": 1}, params={"tab": [1.0, 2.0, 3.0, 4.0]})
    assert value(block, u=[i]) == (want,)
    assert element_at(np.array([9.0, 1.0, 2.0, 3.0, 4.0]), 1, 4, i) == want


def test_a_nan_index_gives_nan():
    block = Expression("tab[x]", inputs={"x": 1}, params={"tab": [1.0, 2.0]})
    assert math.isnan(value(block, u=[math.nan])[0])


@pytest.mark.parametrize("params, words", [
    ({"tab": [[1.0, 2.0], [3.0, 4.0]]}, "flat list"),
    ({"tab": []}, "non-empty"),
    ({"tab": "abc"}, "must be a number or a list of numbers"),
    ({"x": 1.0}, "has the name of an input"),
    ({"t": 1.0}, "has the name of the time"),
])
def test_parameter_shapes_and_names_are_checked(params, words):
    with pytest.raises(ExpressionError, match=words):
        Expression("x", inputs={"x": 1}, params=params)


# -- interp ---------------------------------------------------------------------------------
def test_interp_equals_numpy_interp():
    rng = np.random.default_rng(7)
    xs = np.cumsum(rng.uniform(0.1, 1.0, 9)) - 2.0
    ys = rng.normal(size=9)
    block = Expression("interp(x, xs, ys)", inputs={"x": 1},
                       params={"xs": xs.tolist(), "ys": ys.tolist()})
    pts = np.concatenate([rng.uniform(xs[0] - 1, xs[-1] + 1, 2000), xs, [-1e300, 1e300]])
    got = np.array([value(block, u=[x])[0] for x in pts])
    np.testing.assert_allclose(got, np.interp(pts, xs, ys), rtol=1e-15, atol=1e-15)
    assert math.isnan(value(block, u=[math.nan])[0])
    # the same function on arrays (the compiled path's argument type)
    s = np.concatenate([xs, ys])
    assert interp_table(0.3, s, 0, s, 9, 9) == pytest.approx(np.interp(0.3, xs, ys), abs=1e-15)


@pytest.mark.parametrize("text, params, words", [
    ("interp(t, q, ys)", {"ys": [1.0, 2.0]}, "breakpoints xs of interp(x, xs, ys) must be"),
    ("interp(t, xs, 2)", {"xs": [1.0, 2.0]}, "values ys of interp(x, xs, ys) must be"),
    ("interp(t, xs, ys)", {"xs": [1.0, 2.0], "ys": [1.0, 2.0, 3.0]}, "tables of equal size"),
    ("interp(t, xs, ys)", {"xs": [1.0], "ys": [1.0]}, "at least 2"),
    ("interp(t, xs, ys)", {"xs": [1.0, 1.0], "ys": [1.0, 2.0]}, "strictly increasing"),
    ("interp(t, xs, ys)", {"xs": [0.0, math.nan], "ys": [1.0, 2.0]}, "finite"),
    ("interp(t, xs)", {"xs": [0.0, 1.0]}, "interp() takes 3 arguments, got 2"),
])
def test_interp_tables_are_checked(text, params, words):
    with pytest.raises(ExpressionError) as info:
        Expression(text, inputs={"q": 2}, params=params)
    assert words in str(info.value), str(info.value)


def test_vector_parameters_and_interp_from_a_file():
    text = ('wires = ["c.y -> f.u"]\n[blocks.c]\ntype = "Clock"\n'
            '[blocks.f]\ntype = "Expression"\nexpr = ["interp(u, ts, ys)", "ys[1]"]\n'
            'inputs = { u = 1 }\nparams = { ts = [0, 1, "${t2}"], ys = [0.0, 2.0, 0.0] }\n'
            '[parameters]\nt2 = 3.0\n')
    d = loads_diagram(text)
    res = bs.simulate(d.build(), 3.0, dt=0.5, log=["f.y"])
    np.testing.assert_allclose(res["f.y"][:, 0], np.interp(res.t, [0, 1, 3], [0, 2, 0]))
    assert np.all(res["f.y"][:, 1] == 2.0)


# -- vector inputs on the compiled path ----------------------------------------------------------
def constructs_diagram() -> bs.Diagram:
    """Every new construct in one vector Expression, fed by a vector and integrated."""
    d = bs.Diagram("constructs")
    d.add("c", Constant([0.7, -1.2, 2.5]))
    d.add("clock", Expression("t"))
    d.add("e", Expression(
        ["q[0]*q[1] + tab[-1]", "tab[s*4]", "interp(s, ts, ys)",
         "1 if 0.2 < s <= 0.6 and not q[2] < 0 or s > 0.9 else -1", "sin(q[-1]) * k"],
        inputs={"q": 3, "s": 1},
        params={"tab": [1.0, 2.0, 4.0, 8.0], "ts": [0.0, 0.5, 1.0], "ys": [0.0, 1.0, -1.0],
                "k": 3.0}))
    d.add("i", Integrator(x0=[0.0] * 5))
    d.connect("c.y -> e.q")
    d.connect("clock.y -> e.s")
    d.connect("e.y -> i.u")
    return d


@pytest.fixture(scope="module")
def constructs():
    pytest.importorskip("numba")
    return constructs_diagram().build()


def test_vector_expression_compiles_and_equals_the_plain_path(constructs):
    kw = {"dt": 0.01, "log_dt": 0.05, "breakpoints": [0.2, 0.25, 0.5, 0.6, 0.75, 0.9]}
    fast = bs.simulate(constructs, 1.0, fast=True, **kw)
    plain = bs.simulate(constructs, 1.0, fast=False, **kw)
    assert fast.meta["fast_path"]["used"] is True
    np.testing.assert_allclose(fast.X, plain.X, rtol=1e-12, atol=1e-12)
    y = plain["e.y"]
    s = plain.t
    np.testing.assert_allclose(y[:, 2], np.interp(s, [0, 0.5, 1], [0, 1, -1]), atol=1e-12)
    assert np.all(y[:, 0] == 0.7 * -1.2 + 8.0)
    assert np.all(y[:, 4] == math.sin(2.5) * 3.0)
    batch = bs.simulate_batch(constructs, 1.0, n=2, fast=False, **kw)
    np.testing.assert_allclose(batch[0].X, plain.X, rtol=1e-12, atol=1e-12)


def test_a_python_function_block_is_named_when_the_fast_path_is_required():
    pytest.importorskip("numba")
    d = bs.Diagram("py")
    d.add("f", Function(lambda t, u: [2.0 * u[0]], inputs={"u": 1}, outputs={"y": 1}))
    d.add("c", Constant(1.0))
    d.connect("c.y -> f.u")
    with pytest.raises(bs.FastPathError) as info:
        bs.simulate(d.build(), 0.1, fast=True)
    msg = str(info.value)
    assert "block 'f' (Function)" in msg and "Python code numba cannot compile" in msg, msg


_LOOKUP = {"a": 2.0}  # a dict: numba cannot type it


class _DictBlock(Block):
    """A hand-written block whose kernel reads a dict (not compilable)."""

    def __init__(self) -> None:
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()})

    @staticmethod
    def outputs(t, x, u, p):
        return (u[0] * _LOOKUP["a"],)


def test_a_kernel_numba_rejects_is_named_with_the_construct():
    pytest.importorskip("numba")
    d = bs.Diagram("dict_kernel")
    d.add("c", Constant(1.0))
    d.add("b", _DictBlock())
    d.connect("c.y -> b.u")
    with pytest.raises(bs.FastPathError) as info:
        bs.simulate(d.build(), 0.1, fast=True)
    msg = str(info.value)
    assert "block 'b' (_DictBlock)" in msg and "_LOOKUP" in msg and "dict" in msg, msg


# -- the bicycle (RVC2 Fig. 4.2, bdsim's rvc4_2) ---------------------------------------------------
def exact_bicycle(t: np.ndarray, v: float = 1.0, L: float = 1.0, g: float = 0.5) -> np.ndarray:
    """The exact path: straight lines and circular arcs of radius L / tan(gamma)."""
    pieces = [(0.0, 3.0, 0.0), (3.0, 4.0, g), (4.0, 5.0, 0.0), (5.0, 6.0, -g),
              (6.0, math.inf, 0.0)]
    q = np.zeros((len(t), 3))
    for k, tk in enumerate(t):
        x = y = th = 0.0
        for a, b, gamma in pieces:
            if tk <= a:
                break
            tau = min(tk, b) - a
            if gamma == 0.0:
                x, y = x + v * tau * math.cos(th), y + v * tau * math.sin(th)
            else:
                R = L / math.tan(gamma)
                th1 = th + v * tau / R
                x, y = x + R * (math.sin(th1) - math.sin(th)), y - R * (math.cos(th1)
                                                                        - math.cos(th))
                th = th1
        q[k] = x, y, th
    return q


@pytest.fixture(scope="module")
def bicycle():
    pytest.importorskip("numba")
    return DiagramFile.read(BICYCLE)


def test_bicycle_compiles_and_follows_the_exact_arcs(bicycle):
    res = bicycle.simulate(fast=True)
    assert res.meta["fast_path"]["used"] is True
    q = res["q.y"]
    assert res.t[-1] == 10.0 and q.shape == (201, 3)
    np.testing.assert_allclose(q, exact_bicycle(res.t), rtol=0, atol=1e-9)
    # the turns: radius L / tan(0.5) = 1.83 m, a heading change of 1 / R rad per second each
    assert abs(q[-1, 2]) < 1e-9 and q[-1, 0] > 9.0
    plain = bicycle.simulate(fast=False)
    np.testing.assert_allclose(plain["q.y"], q, rtol=0, atol=1e-12)
