"""The block-type registry: names a diagram file may use in ``type = "..."``, and run scripts.

A block type is a name bound to a *factory*: a :class:`~blocksim.block.Block` subclass or any
callable returning a Block or a :class:`~blocksim.diagram.Diagram`. The factory's signature
(names, defaults, annotations) is the parameter schema a diagram file is checked against, so
registering a type needs no extra declaration::

    from blocksim.io import register_block_type
    register_block_type("TD", TD, doc="tracking differentiator, eq. (18)")

Packages add their types through the entry-point group ``blocksim.blocks``. **Plugin
contract**: the entry point names a callable ``register(registrar)``. ``registrar`` is a
:class:`Registrar`: calling it, ``registrar(name, factory, doc=...)``, is
:func:`register_block_type`, and it also has the attributes ``register_block_type`` and
``register_runner``. A callable taking no parameters is called with none (it then imports
this module itself). In ``pyproject.toml``::

    [project.entry-points."blocksim.blocks"]
    ahv = "ahv_blocks.registry:register"

Plugins are loaded once, lazily: the first time a name is asked for that the built-in library
does not have, or the full list is asked for. A plugin that fails to import or register does
not break the registry; its error is recorded and reported only when a missing name is asked
for (the "unknown block type" message says which plugin failed and why).

*Runners* are named scenario scripts a diagram file may select with ``[run] runner = "name"``
(see :func:`register_runner`); files never name Python modules, so nothing is imported because
a file said so.
"""

from __future__ import annotations

import inspect
import re
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..errors import DiagramError, suggest
from ..expr import ExpressionError

#: Entry-point group scanned for plugins.
ENTRY_POINT_GROUP = "blocksim.blocks"

#: ``type`` value reserved for subsystems in diagram files.
SUBSYSTEM = "subsystem"

_TYPE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


# -- parameter kinds ----------------------------------------------------------------------------
class _Mismatch(Exception):
    """A value does not fit a kind (internal; turned into a DiagramError by the caller)."""


def _describe_value(v: Any) -> str:
    if isinstance(v, bool):
        return f"the boolean {str(v).lower()}"
    if isinstance(v, str):
        short = v if len(v) <= 40 else v[:37] + "..."
        return f"the string {short!r}"
    if isinstance(v, int):
        return f"the integer {v}"
    if isinstance(v, float):
        return f"the number {v!r}"
    if isinstance(v, list):
        return f"a list of {len(v)} element{'s' if len(v) != 1 else ''}"
    if isinstance(v, dict):
        return "a table"
    return f"a {type(v).__name__}"


class Kind:
    """What a parameter accepts from a file; ``convert`` checks and normalises a value."""

    text = "any value"

    def convert(self, v: Any) -> Any:
        _plain_check(v)
        return v

    def __str__(self) -> str:
        return self.text


def _plain_check(v: Any) -> None:
    # Only what TOML itself produces may reach a factory; dates and times are refused because
    # no block parameter means a date.
    if isinstance(v, (bool, int, float, str)):
        return
    if isinstance(v, list):
        for x in v:
            _plain_check(x)
        return
    if isinstance(v, dict):
        for x in v.values():
            _plain_check(x)
        return
    raise _Mismatch(f"a plain value (number, string, boolean, list or table), got "
                    f"{_describe_value(v)}")


class NumberKind(Kind):
    """A float (integers are accepted and converted)."""

    text = "a number"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Mismatch(self.text)
        return float(v)


class LooseNumberKind(Kind):
    """An int or float kept as given (unannotated parameter with a numeric default)."""

    text = "a number"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _Mismatch(self.text)
        return v


class IntKind(Kind):
    """An integer (a float with an integral value is accepted)."""

    text = "an integer"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool):
            raise _Mismatch(self.text)
        if isinstance(v, int):
            return v
        if isinstance(v, float) and v.is_integer():
            return int(v)
        raise _Mismatch(self.text)


class BoolKind(Kind):
    """``true`` or ``false``."""

    text = "a boolean (true or false)"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, bool):
            raise _Mismatch(self.text)
        return v


class StrKind(Kind):
    """A string."""

    text = "a string"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, str):
            raise _Mismatch(self.text)
        return v


class ChoiceKind(Kind):
    """One of a fixed set of literal values (``typing.Literal``)."""

    def __init__(self, values: Sequence[Any]):
        self.values = list(values)
        self.text = "one of " + ", ".join(repr(x) for x in self.values)

    def convert(self, v: Any) -> Any:
        if v not in self.values or isinstance(v, bool) != any(isinstance(x, bool)
                                                              for x in self.values):
            raise _Mismatch(self.text)
        return v


class ListKind(Kind):
    """A list whose elements are of one kind."""

    def __init__(self, item: Kind):
        self.item = item
        self.text = "a list" if isinstance(item, AnyKind) else f"a list of {_plural(item)}"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, list):
            raise _Mismatch(self.text)
        out = []
        for i, x in enumerate(v):
            try:
                out.append(self.item.convert(x))
            except _Mismatch:
                raise _Mismatch(f"{self.text}; element {i} is {_describe_value(x)}") from None
        return out


class ArrayKind(Kind):
    """A number, or (nested) lists of numbers forming a rectangular array."""

    text = "a number or a (nested) list of numbers"

    def convert(self, v: Any) -> Any:
        _numbers_only(v, self.text)
        if isinstance(v, list):
            try:
                np.asarray(v, dtype=float)
            except ValueError:
                raise _Mismatch(f"{self.text} with rows of equal length") from None
        return v


def _numbers_only(v: Any, text: str) -> None:
    if isinstance(v, list):
        for x in v:
            _numbers_only(x, text)
    elif isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Mismatch(f"{text}; found {_describe_value(v)}")


class TableKind(Kind):
    """A TOML table (inline ``{a = 1}`` or a sub-table) with string keys and typed values."""

    def __init__(self, value: Kind):
        self.value = value
        self.text = "a table" if isinstance(value, AnyKind) else \
            f"a table of {_plural(value)}"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, dict):
            raise _Mismatch(self.text)
        out = {}
        for k, x in v.items():
            try:
                out[k] = self.value.convert(x)
            except _Mismatch:
                raise _Mismatch(f"{self.text}; key {k!r} is {_describe_value(x)}") from None
        return out


class UnionKind(Kind):
    """Any of several kinds, tried in order."""

    def __init__(self, kinds: Sequence[Kind]):
        self.kinds = list(kinds)
        self.text = " or ".join(str(k) for k in self.kinds)

    def convert(self, v: Any) -> Any:
        for k in self.kinds:
            try:
                return k.convert(v)
            except _Mismatch:
                continue
        raise _Mismatch(self.text)


class AnyKind(Kind):
    """Any plain TOML value."""


class UnsupportedKind(Kind):
    """A Python-only parameter (a callable, an object): it cannot come from a file."""

    def __init__(self, what: str):
        self.text = f"a Python {what}, which a diagram file cannot give"

    def convert(self, v: Any) -> Any:
        raise _Mismatch(self.text)


def _plural(k: Kind) -> str:
    return {"a number": "numbers", "an integer": "integers", "a string": "strings",
            "a boolean (true or false)": "booleans"}.get(str(k), f"values ({k})")


def kind_of_annotation(ann: Any) -> Kind:
    """Map a type annotation to the :class:`Kind` a file value is checked against."""
    if ann is inspect.Parameter.empty or ann is Any or ann is object:
        return AnyKind()
    if isinstance(ann, str):
        return _kind_of_string(ann)
    if ann is float:
        return NumberKind()
    if ann is bool:
        return BoolKind()
    if ann is int:
        return IntKind()
    if ann is str:
        return StrKind()
    if ann is np.ndarray:
        return ArrayKind()
    origin = typing.get_origin(ann)
    args = typing.get_args(ann)
    if origin in (typing.Union, types.UnionType):
        kinds = [kind_of_annotation(a) for a in args if a is not type(None)]
        if any(isinstance(k, AnyKind) for k in kinds):
            return AnyKind()
        return kinds[0] if len(kinds) == 1 else UnionKind(kinds)
    if origin is typing.Literal:
        return ChoiceKind(args)
    if origin is np.ndarray:
        return ArrayKind()
    if ann in (list, tuple) or origin in (list, tuple, Sequence, Iterable) or (
            isinstance(origin, type) and issubclass(origin, Iterable)
            and not issubclass(origin, (str, Mapping))):
        item_args = [a for a in args if a is not Ellipsis]
        item = kind_of_annotation(item_args[0]) if len(set(item_args)) == 1 else AnyKind()
        return ListKind(item)
    if ann is dict or origin in (dict, Mapping) or (
            isinstance(origin, type) and issubclass(origin, Mapping)):
        return TableKind(kind_of_annotation(args[1]) if len(args) == 2 else AnyKind())
    if origin is not None and origin in (Callable, typing.Callable) or ann is Callable:
        return UnsupportedKind("callable")
    if isinstance(ann, type):
        return UnsupportedKind(f"{ann.__name__} object")
    return AnyKind()


def _kind_of_string(ann: str) -> Kind:
    """Best effort for annotations that could not be resolved (forward references)."""
    parts = [p.strip() for p in ann.split("|") if p.strip() != "None"]
    simple = {"float": NumberKind, "int": IntKind, "bool": BoolKind, "str": StrKind}
    kinds = [simple[p]() for p in parts if p in simple]
    if len(kinds) == len(parts) and kinds:
        return kinds[0] if len(kinds) == 1 else UnionKind(kinds)
    return AnyKind()


def kind_of_default(default: Any) -> Kind:
    """Kind of an unannotated parameter, from its default value."""
    if isinstance(default, bool):
        return BoolKind()
    if isinstance(default, (int, float)):
        return LooseNumberKind()
    if isinstance(default, str):
        return StrKind()
    return AnyKind()


# -- block types --------------------------------------------------------------------------------
class ParameterError(DiagramError):
    """A block parameter is unknown, missing or of the wrong kind.

    ``param`` names the parameter (``None`` for missing ones), ``detail`` is the message
    without the location.
    """

    def __init__(self, where: str, param: str | None, detail: str):
        super().__init__(f"{where}: {detail}" if where else detail)
        self.param = param
        self.detail = detail


@dataclass(frozen=True)
class ParamSpec:
    """One constructor parameter of a block type."""

    name: str
    kind: Kind
    required: bool
    default: Any = None
    positional_only: bool = False


@dataclass
class BlockType:
    """A registered block type: its name, factory, schema and where it came from."""

    name: str
    factory: Callable[..., Any]
    doc: str = ""
    params: dict[str, ParamSpec] = field(default_factory=dict)
    #: True when the factory takes ``**kwargs`` (any extra parameter is accepted).
    var_keyword: bool = False
    origin: str = "user"

    def describe(self) -> str:
        """Multi-line description: name, doc, parameters with kinds and defaults."""
        rows = [f"{self.name}: {self.doc}" if self.doc else self.name]
        for p in self.params.values():
            d = "required" if p.required else f"default {p.default!r}"
            rows.append(f"  {p.name}: {p.kind} ({d})")
        if self.var_keyword:
            rows.append("  ...: further parameters are accepted")
        return "\n".join(rows)

    def convert(self, values: Mapping[str, Any], where: str = "") -> dict[str, Any]:
        """Check ``values`` against the schema; raise :class:`ParameterError` naming ``where``."""
        out: dict[str, Any] = {}
        for key, v in values.items():
            spec = self.params.get(key)
            if spec is None:
                if self.var_keyword:
                    try:
                        out[key] = AnyKind().convert(v)
                    except _Mismatch as e:
                        raise ParameterError(where, key, f"parameter {key!r}: expected {e}"
                                             ) from None
                    continue
                known = ", ".join(self.params) or "none"
                raise ParameterError(where, key, f"{self.name} has no parameter {key!r}"
                                     + suggest(key, self.params)
                                     + f"; its parameters are: {known}")
            try:
                out[key] = spec.kind.convert(v)
            except _Mismatch as e:
                raise ParameterError(where, key, f"parameter {key!r}: expected {e}, got "
                                     f"{_describe_value(v)}") from None
        missing = [p for p in self.params.values() if p.required and p.name not in out]
        if missing:
            what = ", ".join(f"{p.name!r} ({p.kind})" for p in missing)
            raise ParameterError(where, None, f"{self.name} is missing required parameter"
                                 f"{'s' if len(missing) > 1 else ''} {what}")
        return out

    def create(self, values: Mapping[str, Any], where: str) -> Any:
        """Check ``values`` and call the factory; any failure is a :class:`DiagramError`."""
        kwargs = self.convert(values, where)
        args = [kwargs.pop(p.name) for p in self.params.values()
                if p.positional_only and p.name in kwargs]
        try:
            obj = self.factory(*args, **kwargs)
        except ExpressionError as e:
            raise ExpressionError(f"{where}: {e}") from None
        except DiagramError as e:
            raise DiagramError(f"{where}: {e}") from None
        except Exception as e:  # noqa: BLE001 - any constructor failure is a diagram mistake
            # A block constructor validates its own arguments with whatever exception suits
            # it; from a file all of them mean "these parameters are wrong".
            raise DiagramError(f"{where}: {self.name} could not be built from these "
                               f"parameters: {type(e).__name__}: {e}") from e
        from ..block import Block
        from ..diagram import Diagram

        if not isinstance(obj, (Block, Diagram)):
            raise DiagramError(f"{where}: the factory of block type {self.name!r} returned a "
                               f"{type(obj).__name__}, not a Block or Diagram")
        return obj


def _schema(factory: Callable[..., Any]) -> tuple[dict[str, ParamSpec], bool]:
    if isinstance(factory, type):
        fn: Any = factory.__init__
        drop_first = True
    else:
        fn, drop_first = factory, False
    sig = inspect.signature(fn)
    try:
        hints = typing.get_type_hints(fn)
    except Exception:  # noqa: BLE001 - unresolvable forward references: fall back per name
        hints = {}
    params: dict[str, ParamSpec] = {}
    var_kw = False
    for i, (name, p) in enumerate(sig.parameters.items()):
        if drop_first and i == 0:
            continue
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            var_kw = True
            continue
        if p.kind is inspect.Parameter.VAR_POSITIONAL:
            continue
        ann = hints.get(name, p.annotation)
        if ann is inspect.Parameter.empty:
            kind = (kind_of_default(p.default) if p.default is not inspect.Parameter.empty
                    else AnyKind())
        else:
            kind = kind_of_annotation(ann)
        required = p.default is inspect.Parameter.empty
        params[name] = ParamSpec(name, kind, required,
                                 None if required else p.default,
                                 p.kind is inspect.Parameter.POSITIONAL_ONLY)
    return params, var_kw


# -- the registry itself ------------------------------------------------------------------------
class Runner(Protocol):
    """A scenario runner: ``fn(spec, out_dir, *, overrides, param_set, t_end, progress) -> int``.

    ``spec`` is the :class:`~blocksim.io.load.DiagramFile` named on the command line (it builds
    the diagram with any parameter set and overrides), ``out_dir`` the output directory (created
    before the call), ``overrides`` the ``--set`` values (``{"name": value}``), ``param_set`` the
    ``--param-set`` name or ``None``, ``t_end`` the ``--t-end`` value or ``None`` (use the
    file's), ``progress`` a callable taking the simulated time for a progress bar, or ``None``.
    The return value is the process exit code (0 ok, 1 simulation failure, 2 bad input).
    """

    def __call__(self, spec: Any, out_dir: Any, *, overrides: Mapping[str, Any],
                 param_set: str | None, t_end: float | None,
                 progress: Callable[[float], None] | None) -> int: ...


@dataclass
class RunnerEntry:
    """A registered runner."""

    name: str
    fn: Callable[..., int]
    doc: str = ""
    origin: str = "user"


_types: dict[str, BlockType] = {}
_by_factory: dict[Any, str] = {}
_runners: dict[str, RunnerEntry] = {}
_plugin_errors: dict[str, str] = {}
_plugins_loaded = False
_current_origin = "user"


def _first_line(doc: str | None) -> str:
    return (inspect.cleandoc(doc).splitlines() or [""])[0] if doc else ""


def register_block_type(name: str, factory: Callable[..., Any], *, doc: str | None = None,
                        replace: bool = False) -> BlockType:
    """Register ``factory`` (a Block subclass or a callable returning a Block or Diagram).

    Args:
        name: the ``type`` a diagram file uses: an identifier, optionally dotted
            (``"ahv.Plant"``). ``"subsystem"`` is reserved.
        factory: what builds the block; its signature is the parameter schema.
        doc: one line shown by ``blocksim types`` (default: the first docstring line).
        replace: allow re-registering ``name`` with a different factory.

    Registering the same factory under the same name twice is a no-op.
    """
    if not isinstance(name, str) or not _TYPE_NAME.fullmatch(name):
        raise DiagramError(f"block type name {name!r} is not an identifier (dots allowed)")
    if name == SUBSYSTEM:
        raise DiagramError(f"block type name {SUBSYSTEM!r} is reserved for subsystems")
    if not callable(factory):
        raise DiagramError(f"block type {name!r}: factory {factory!r} is not callable")
    old = _types.get(name)
    if old is not None and old.factory is not factory and not replace:
        raise DiagramError(f"block type {name!r} is already registered (by {old.origin}, as "
                           f"{_qualname(old.factory)}); pass replace=True to override")
    if old is not None and old.factory is factory:
        return old
    params, var_kw = _schema(factory)
    bt = BlockType(name, factory, doc if doc is not None else _first_line(factory.__doc__),
                   params, var_kw, _current_origin)
    _types[name] = bt
    _by_factory.setdefault(factory, name)
    if isinstance(factory, type) and "registry_name" not in factory.__dict__:
        # Block.type_name reads this: blocks show (and files write) their registered name.
        factory.registry_name = name
    return bt


def register_runner(name: str, fn: Callable[..., int], *, doc: str | None = None,
                    replace: bool = False) -> RunnerEntry:
    """Register a scenario runner a diagram file can select with ``[run] runner = name``.

    ``fn(spec, out_dir, *, overrides, param_set, t_end, progress) -> int`` (see
    :class:`Runner`).
    """
    if not isinstance(name, str) or not _TYPE_NAME.fullmatch(name):
        raise DiagramError(f"runner name {name!r} is not an identifier (dots allowed)")
    if not callable(fn):
        raise DiagramError(f"runner {name!r}: {fn!r} is not callable")
    old = _runners.get(name)
    if old is not None and old.fn is not fn and not replace:
        raise DiagramError(f"runner {name!r} is already registered (by {old.origin}); pass "
                           "replace=True to override")
    entry = RunnerEntry(name, fn, doc if doc is not None else _first_line(fn.__doc__),
                        _current_origin)
    _runners[name] = entry
    return entry


class Registrar:
    """What a plugin's ``register`` receives: callable as :func:`register_block_type`."""

    register_block_type = staticmethod(register_block_type)
    register_runner = staticmethod(register_runner)

    def __call__(self, name: str, factory: Callable[..., Any], *, doc: str | None = None,
                 replace: bool = False) -> BlockType:
        return register_block_type(name, factory, doc=doc, replace=replace)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _entry_points() -> list[Any]:
    from importlib.metadata import entry_points

    return list(entry_points(group=ENTRY_POINT_GROUP))


def load_plugins(*, force: bool = False) -> dict[str, str]:
    """Load the ``blocksim.blocks`` entry points (once); returns the plugin errors."""
    global _plugins_loaded, _current_origin
    if _plugins_loaded and not force:
        return dict(_plugin_errors)
    _plugins_loaded = True
    try:
        eps = _entry_points()
    except Exception as e:  # noqa: BLE001 - broken metadata must not break the registry
        _plugin_errors["<entry points>"] = f"{type(e).__name__}: {e}"
        return dict(_plugin_errors)
    seen: set[tuple[str, str]] = set()
    for ep in eps:
        # The same distribution can be visible twice (an editable install plus a source tree
        # on sys.path): load each entry point once.
        if (ep.name, ep.value) in seen:
            continue
        seen.add((ep.name, ep.value))
        label = f"{ep.name} ({ep.value})"
        _current_origin = f"plugin {label}"
        try:
            fn = ep.load()
            _call_plugin(fn)
            _plugin_errors.pop(label, None)
        except Exception as e:  # noqa: BLE001 - record and report when a name is missing
            _plugin_errors[label] = f"{type(e).__name__}: {e}"
        finally:
            _current_origin = "user"
    return dict(_plugin_errors)


def _call_plugin(fn: Callable[..., Any]) -> None:
    try:
        sig = inspect.signature(fn)
        takes_arg = any(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)
                        for p in sig.parameters.values())
    except (TypeError, ValueError):
        takes_arg = True
    if takes_arg:
        fn(Registrar())
    else:
        fn()


def plugin_errors() -> dict[str, str]:
    """Plugins that failed to load: ``"name (module:attr)" -> "ErrorType: message"``."""
    load_plugins()
    return dict(_plugin_errors)


def _plugin_note() -> str:
    if not _plugin_errors:
        return ""
    items = "; ".join(f"plugin {k} failed to load: {v}" for k, v in _plugin_errors.items())
    return f". Note: {items} (its block types and runners are unavailable)"


def get_block_type(name: str) -> BlockType:
    """The registered type ``name``; unknown names raise :class:`DiagramError` with hints."""
    if not isinstance(name, str):
        raise DiagramError(f"block type must be a string, got {_describe_value(name)}")
    if name not in _types:
        load_plugins()
    if name not in _types:
        close = [n for n in _types if n.lower() == name.lower()]
        hint = f" (did you mean '{close[0]}'?)" if close else suggest(name, _types)
        raise DiagramError(f"unknown block type {name!r}{hint}{_plugin_note()}")
    return _types[name]


def block_types() -> dict[str, BlockType]:
    """All registered block types (plugins loaded), by name."""
    load_plugins()
    return dict(sorted(_types.items()))


def type_name_of(block: Any) -> str | None:
    """The registered name whose factory is exactly ``type(block)``, or ``None``."""
    name = _by_factory.get(type(block))
    if name is None:
        load_plugins()
        name = _by_factory.get(type(block))
    return name


def get_runner(name: str) -> RunnerEntry:
    """The registered runner ``name``; unknown names raise :class:`DiagramError`."""
    if not isinstance(name, str):
        raise DiagramError(f"runner must be a string, got {_describe_value(name)}")
    if name not in _runners:
        load_plugins()
    if name not in _runners:
        hint = suggest(name, _runners) or (" (no runner is registered; packages register "
                                           "theirs with blocksim.io.register_runner)")
        raise DiagramError(f"unknown runner {name!r}{hint}{_plugin_note()}")
    return _runners[name]


def runners() -> dict[str, RunnerEntry]:
    """All registered runners (plugins loaded), by name."""
    load_plugins()
    return dict(sorted(_runners.items()))


def _register_builtins() -> None:
    global _current_origin
    from ..library import (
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
        Step,
        Sum,
    )

    _current_origin = "blocksim"
    try:
        # Function is deliberately absent: its parameters are Python callables, which a file
        # cannot (and must not) supply.
        for cls in (Constant, Step, Clock, Sum, Gain, Product, Saturation, Integrator, LTI, Mux,
                    Demux, Expression):
            register_block_type(cls.__name__, cls)
    finally:
        _current_origin = "user"


_register_builtins()
