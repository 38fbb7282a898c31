"""The block-type registry: built-ins, typed parameters from signatures, plugins, runners."""

from __future__ import annotations

import sys
import textwrap
from collections.abc import Sequence
from typing import Any, Literal

import pytest

from blocksim.errors import DiagramError
from blocksim.files import registry
from blocksim.files.registry import (
    block_types,
    get_block_type,
    get_runner,
    register_block_type,
    register_runner,
)
from blocksim.model.block import Block
from blocksim.model.ports import Port

BUILTINS = {"Constant", "Step", "Clock", "Sum", "Gain", "Product", "Saturation", "Integrator",
            "LTI", "Mux", "Demux", "Expression"}


@pytest.fixture
def clean_registry():
    """Restore the registry's global state after a test that registers things."""
    saved = (dict(registry._types), dict(registry._by_factory), dict(registry._runners),
             dict(registry.plugin_loader.errors), registry.plugin_loader.loaded)
    yield registry
    registry._types.clear()
    registry._types.update(saved[0])
    registry._by_factory.clear()
    registry._by_factory.update(saved[1])
    registry._runners.clear()
    registry._runners.update(saved[2])
    registry.plugin_loader.errors.clear()
    registry.plugin_loader.errors.update(saved[3])
    registry.plugin_loader.loaded = saved[4]


class Typed(Block):
    """A block with one parameter of every kind."""

    def __init__(self, gain: float, n: int = 2, name: str = "x", flag: bool = False,
                 vec: Sequence[float] = (1.0, 2.0), mode: Literal["fast", "slow"] = "fast",
                 anything: Any = None, untyped=0.5):
        super().__init__(outputs={"y": Port((), reads=())}, params={"gain": gain})

    @staticmethod
    def outputs(t, x, u, p):
        return p


def test_builtin_types():
    names = set(block_types())
    assert names >= BUILTINS
    assert "Function" not in names and "Inport" not in names
    assert get_block_type("Gain").params["k"].required is False
    assert get_block_type("Expression").params["expr"].required is True


def test_unknown_type_suggests():
    # the nearest name first (LimitedIntegrator and DiscreteIntegrator follow it)
    with pytest.raises(DiagramError, match=r"unknown block type 'Integrater' \(did you mean "
                                           r"'Integrator'( or '\w+')*\?\)"):
        get_block_type("Integrater")


def test_parameter_kinds_from_signature(clean_registry):
    bt = register_block_type("test.Typed", Typed)
    got = bt.convert({"gain": 2, "n": 3.0, "name": "a", "flag": True, "vec": [1, 2.5],
                      "mode": "slow", "anything": {"a": [1, "b"]}, "untyped": 3})
    assert got["gain"] == 2.0 and isinstance(got["gain"], float)
    assert got["n"] == 3 and isinstance(got["n"], int)
    assert got["vec"] == [1.0, 2.5]
    assert got["untyped"] == 3
    bad = [({"gain": "2"}, "parameter 'gain': expected a number, got the string '2'"),
           ({"gain": True}, "expected a number, got the boolean true"),
           ({"gain": 1, "n": 2.5}, "parameter 'n': expected an integer"),
           ({"gain": 1, "flag": 1}, "parameter 'flag': expected a boolean"),
           ({"gain": 1, "vec": [1, "x"]}, "expected a list of numbers; element 1 is the "
                                          "string 'x'"),
           ({"gain": 1, "mode": "medium"}, "expected one of 'fast', 'slow'"),
           ({"gain": 1, "untyped": "z"}, "parameter 'untyped': expected a number"),
           ({"gain": 1, "gian": 1}, "test.Typed has no parameter 'gian' (did you mean 'gain'"),
           ({}, "missing required parameter 'gain' (a number)")]
    for values, msg in bad:
        with pytest.raises(registry.ParameterError) as info:
            bt.convert(values, "here")
        assert msg in str(info.value) and str(info.value).startswith("here: ")
    assert Typed(1.0).type_name == "test.Typed"
    assert registry.type_name_of(Typed(1.0)) == "test.Typed"


def test_registration_rules(clean_registry):
    register_block_type("test.A", Typed)
    register_block_type("test.A", Typed)  # same factory again: no-op
    with pytest.raises(DiagramError, match="already registered"):
        register_block_type("test.A", lambda: None)
    register_block_type("test.A", lambda: Typed(1.0), replace=True)
    with pytest.raises(DiagramError, match="reserved"):
        register_block_type("subsystem", Typed)
    with pytest.raises(DiagramError, match="not an identifier"):
        register_block_type("a b", Typed)
    with pytest.raises(DiagramError, match="not callable"):
        register_block_type("test.B", 3)


def test_factory_function_and_failures(clean_registry):
    def make(k: float = 1.0):
        """Make a constant."""
        from blocksim.library import Constant

        if k < 0:
            raise ValueError("k must be >= 0")
        return Constant(k)

    bt = register_block_type("test.make", make)
    assert bt.doc == "Make a constant."
    assert bt.create({"k": 2.0}, "w").params["value"] == 2.0
    with pytest.raises(DiagramError, match=r"w: test.make could not be built from these "
                                           r"parameters: ValueError: k must be >= 0"):
        bt.create({"k": -1.0}, "w")
    register_block_type("test.bad", lambda: 42)
    with pytest.raises(DiagramError, match="returned a int, not a Block or Diagram"):
        get_block_type("test.bad").create({}, "w")


def test_runner_registry(clean_registry):
    def run(spec, out_dir, *, overrides, param_set, t_end, progress):
        """Run twice."""
        return 0

    register_runner("test.run", run)
    assert get_runner("test.run").fn is run and get_runner("test.run").doc == "Run twice."
    with pytest.raises(DiagramError, match=r"unknown runner 'test.rnu' \(did you mean "
                                           r"'test.run'"):
        get_runner("test.rnu")


def _fake_distribution(tmp_path, name: str, value: str) -> None:
    dist = tmp_path / f"{name}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[blocksim.blocks]\n{name} = {value}\n")


def test_entry_point_plugins(tmp_path, monkeypatch, clean_registry):
    """A working plugin registers types and runners; a broken one is reported, not fatal."""
    (tmp_path / "goodplug.py").write_text(textwrap.dedent("""
        from blocksim.library import Gain

        class Triple(Gain):
            '''Gain of three.'''
            def __init__(self, unit: str | None = None):
                super().__init__(3.0)

        def run(spec, out_dir, *, overrides, param_set, t_end, progress):
            return 0

        def register(registrar):
            registrar("good.Triple", Triple)
            registrar.register_runner("good.run", run)
    """))
    (tmp_path / "noargplug.py").write_text(textwrap.dedent("""
        def register():
            from blocksim.files import register_block_type
            from blocksim.library import Clock
            register_block_type("noarg.Clock", Clock)
    """))
    _fake_distribution(tmp_path, "goodplug", "goodplug:register")
    _fake_distribution(tmp_path, "noargplug", "noargplug:register")
    _fake_distribution(tmp_path, "brokenplug", "no_such_module_xyz.registry:register")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.plugin_loader.loaded = False
    # Built-in names never trigger plugin loading.
    get_block_type("Gain")
    assert registry.plugin_loader.loaded is False
    assert get_block_type("good.Triple").origin.startswith("plugin goodplug")
    assert registry.plugin_loader.loaded is True
    assert get_block_type("noarg.Clock").factory.__name__ == "Clock"
    assert get_runner("good.run").origin.startswith("plugin goodplug")
    errors = registry.plugin_errors()
    assert any("brokenplug" in k and "ModuleNotFoundError" in v for k, v in errors.items())
    with pytest.raises(DiagramError) as info:
        get_block_type("broken.Thing")
    msg = str(info.value)
    assert "unknown block type 'broken.Thing'" in msg
    assert "plugin brokenplug (no_such_module_xyz.registry:register) failed to load" in msg
    assert "No module named 'no_such_module_xyz'" in msg
    for mod in ("goodplug", "noargplug"):
        sys.modules.pop(mod, None)
