"""Every build-time DiagramError case names what is wrong and where."""

from __future__ import annotations

import pytest

import blocksim as bs
from blocksim import Block, Port
from blocksim.library import Constant, Gain, Integrator, Mux, Sum


class Flag(Block):
    """A boolean output (dtype check)."""

    def __init__(self):
        super().__init__(outputs={"on": Port(dtype="bool", reads=())})

    @staticmethod
    def outputs(t, x, u, p):
        return (1.0,)


def base() -> bs.Diagram:
    d = bs.Diagram("top")
    d.add("plant", Integrator())
    d.add("gain", Gain(2.0))
    return d


def test_errors_are_exported_from_the_package_top():
    assert issubclass(bs.AlgebraicLoopError, bs.DiagramError)
    assert issubclass(bs.DiagramError, bs.BlocksimError)


def test_unknown_block_suggests_the_nearest_name():
    d = base()
    with pytest.raises(bs.DiagramError) as err:
        d.connect("plnt.y -> gain.u")
    msg = str(err.value)
    assert "unknown block 'plnt'" in msg and "did you mean 'plant'" in msg
    assert "diagram 'top'" in msg and "plnt.y -> gain.u" in msg


def test_unknown_port_suggests_the_nearest_name():
    d = base()
    with pytest.raises(bs.DiagramError) as err:
        d.connect("plant.yy -> gain.u")
    msg = str(err.value)
    assert "block 'plant' (Integrator) has no output port 'yy'" in msg
    assert "did you mean 'y'" in msg


def test_port_of_the_wrong_direction_is_explained():
    d = base()
    with pytest.raises(bs.DiagramError, match=r"no output port 'u' \('u' is an input port\)"):
        d.connect("gain.u -> plant.u")


def test_shape_mismatch_names_both_endpoints_and_shapes():
    d = bs.Diagram("top")
    d.add("c", Constant([1.0, 2.0, 3.0]))
    d.add("g", Gain(1.0, shape=2))
    with pytest.raises(bs.DiagramError) as err:
        d.connect("c.y -> g.u")
    msg = str(err.value)
    assert "shape mismatch" in msg
    assert "source c.y is (3,)" in msg and "destination g.u is (2,)" in msg
    assert "c.y[0:2]" in msg  # the suggested fix


def test_element_selection_fixes_a_shape_mismatch():
    d = bs.Diagram("top")
    d.add("c", Constant([1.0, 2.0, 3.0]))
    d.add("g", Gain(1.0, shape=2))
    d.connect("c.y[1:3] -> g.u")
    r = bs.simulate(d, 0.01, dt=0.01)
    assert r["g.y"][0].tolist() == [2.0, 3.0]


def test_dtype_mismatch_names_both_endpoints_and_dtypes():
    d = bs.Diagram("top")
    d.add("f", Flag())
    d.add("g", Gain(1.0))
    with pytest.raises(bs.DiagramError) as err:
        d.connect("f.on -> g.u")
    msg = str(err.value)
    assert "dtype mismatch" in msg and "f.on is bool" in msg and "g.u is float64" in msg


def test_unit_mismatch_names_both_endpoints_and_units():
    d = bs.Diagram("top")
    d.add("c", Constant(1.0, unit="m"))
    d.add("g", Gain(1.0, unit_in="s"))
    with pytest.raises(bs.DiagramError) as err:
        d.connect("c.y -> g.u")
    msg = str(err.value)
    assert "unit mismatch" in msg and "c.y is in 'm'" in msg and "g.u expects 's'" in msg
    # An unspecified unit matches anything.
    d.add("h", Gain(1.0))
    d.connect("c.y -> h.u")


def test_unconnected_input_is_named():
    d = base()
    d.connect("plant.y -> gain.u")
    with pytest.raises(bs.DiagramError) as err:
        d.build()
    msg = str(err.value)
    assert "unconnected input: plant.u" in msg


def test_unconnected_input_inside_a_subsystem_names_the_path():
    inner = bs.Diagram("inner")
    inner.add("s", Sum("++"))
    inner.expose_input("a", "s.u1")
    inner.expose_output("y", "s.y")
    d = bs.Diagram("top")
    d.add("c", Constant(1.0))
    d.add("sub", inner)
    d.connect("c.y -> sub.a")
    with pytest.raises(bs.DiagramError, match=r"unconnected input: sub\.s\.u2"):
        d.build()
    # An exposed input nobody drives: the hint names the subsystem input it comes through.
    d2 = bs.Diagram("top2")
    d2.add("sub", inner)
    hint = r"sub\.s\.u1 \(through input 'a' of subsystem 'sub'\)"
    with pytest.raises(bs.DiagramError, match=hint):
        d2.build()


def test_unconnected_vector_input_names_the_missing_elements():
    d = bs.Diagram("top")
    d.add("c", Constant(1.0))
    d.add("m", Mux([1, 2]))
    d.connect("c.y -> m.u1")
    d.connect("c.y -> m.u2[0]")
    with pytest.raises(bs.DiagramError, match=r"unconnected input: m\.u2\[1\]"):
        d.build()


def test_input_driven_twice_names_both_wires():
    d = bs.Diagram("top")
    d.add("a", Constant(1.0))
    d.add("b", Constant(2.0))
    d.add("g", Gain(1.0))
    d.connect("a.y -> g.u")
    d.connect("b.y -> g.u")
    with pytest.raises(bs.DiagramError) as err:
        d.build()
    msg = str(err.value)
    assert "input g.u is driven twice" in msg
    assert "a.y -> g.u" in msg and "b.y -> g.u" in msg


def test_duplicate_block_name():
    d = base()
    with pytest.raises(bs.DiagramError, match=r"duplicate block name 'plant'"):
        d.add("plant", Gain(1.0))


@pytest.mark.parametrize("name", ["2x", "a.b", "a b", ""])
def test_bad_block_name(name):
    with pytest.raises(bs.DiagramError, match="not an identifier"):
        bs.Diagram("top").add(name, Gain(1.0))


def test_algebraic_loop_names_every_port_of_the_cycle_in_order():
    d = bs.Diagram("top")
    d.add("c", Constant(1.0))
    d.add("s", Sum("+-"))
    d.add("g", Gain(2.0))
    d.add("h", Gain(0.5))
    d.connect("c.y -> s.u1")
    d.connect("s.y -> g.u")
    d.connect("g.y -> h.u")
    d.connect("h.y -> s.u2")
    with pytest.raises(bs.AlgebraicLoopError) as err:
        d.build()
    cycle = err.value.cycle
    ring = ["s.y", "g.u", "g.y", "h.u", "h.y", "s.u2"]
    assert len(cycle) == len(ring)
    k = ring.index(cycle[0])
    assert cycle == ring[k:] + ring[:k]  # the same ring, in wiring order
    msg = str(err.value)
    assert "algebraic loop through 6 ports" in msg
    for port in ring:
        assert port in msg
    assert isinstance(err.value, bs.DiagramError)


def test_algebraic_loop_through_a_subsystem_is_found_after_flattening():
    inner = bs.Diagram("inner")
    inner.add("g", Gain(2.0))
    inner.expose_input("u", "g.u")
    inner.expose_output("y", "g.y")
    d = bs.Diagram("top")
    d.add("sub", inner)
    d.add("h", Gain(-1.0))
    d.connect("sub.y -> h.u")
    d.connect("h.y -> sub.u")
    with pytest.raises(bs.AlgebraicLoopError) as err:
        d.build()
    assert set(err.value.cycle) == {"sub.g.u", "sub.g.y", "h.u", "h.y"}


@pytest.mark.parametrize("sel, what", [
    ("c.y[3]", r"\[3\] is out of range for a port of 3 elements"),
    ("c.y[a]", r"\[a\] is not an index"),
    ("c.y[2:1]", r"\[2:1\] is out of range"),
    ("c.y[]", "empty element selection"),
])
def test_bad_element_selection(sel, what):
    d = bs.Diagram("top")
    d.add("c", Constant([1.0, 2.0, 3.0]))
    d.add("g", Gain(1.0))
    with pytest.raises(bs.DiagramError, match=what) as err:
        d.connect(f"{sel} -> g.u")
    assert "c.y" in str(err.value)


@pytest.mark.parametrize("wire", ["c.y g.u", "c.y -> g.u -> h.u", "c -> g.u", "c.y -> g.u[0"])
def test_malformed_wire_text(wire):
    d = bs.Diagram("top")
    d.add("c", Constant(1.0))
    d.add("g", Gain(1.0))
    with pytest.raises(bs.DiagramError, match="bad (wire|endpoint)"):
        d.connect(wire)


def test_block_declaring_feedthrough_from_unknown_input():
    class Bad(Block):
        def __init__(self):
            super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=("v",))})

    with pytest.raises(bs.DiagramError, match=r"output 'y' reads unknown input 'v' \(known: u\)"):
        Bad()


def test_unknown_names_after_build_suggest():
    d = base()
    d.connect("plant.y -> gain.u")
    d.connect("gain.y -> plant.u")
    m = d.build()
    with pytest.raises(bs.DiagramError, match=r"unknown signal 'gain.z'.*'gain.y'"):
        m.signal("gain.z")
    with pytest.raises(bs.DiagramError, match=r"unknown parameter 'gain.kk'.*'gain.k'"):
        m.set_param("gain.kk", 1.0)
    with pytest.raises(bs.DiagramError, match=r"no stateful block 'plnt'.*'plant'"):
        m.initial_state({"plnt": [1.0]})
