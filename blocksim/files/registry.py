"""The block-type registry: names a diagram file may use in ``type = "..."``, and run scripts.

A block type is a name bound to a *factory*: a :class:`~blocksim.model.block.Block` subclass or any
callable returning a Block or a :class:`~blocksim.model.diagram.Diagram`. The factory's signature
(names, defaults, annotations) is the parameter schema a diagram file is checked against, so
registering a type needs no extra declaration::

    from blocksim.files import register_block_type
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

The parameter kinds are in :mod:`blocksim.files.kinds`, block types and runner entries in
:mod:`blocksim.files.blocktypes`, the entry-point loading in :mod:`blocksim.files.plugins`.

*Runners* are named scenario scripts a diagram file may select with ``[run] runner = "name"``
(see :func:`register_runner`); files never name Python modules, so nothing is imported because
a file said so.
"""


from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from blocksim.errors import DiagramError, suggest
from blocksim.files.blocktypes import (
    BlockType,
    ParameterError,
    ParamSpec,
    Runner,
    RunnerEntry,
    RunOption,
    signature_schema,
)
from blocksim.files.kinds import describe_value
from blocksim.files.plugins import PluginLoader

#: Entry-point group scanned for plugins.
ENTRY_POINT_GROUP = "blocksim.blocks"

#: ``type`` value reserved for subsystems in diagram files.
SUBSYSTEM = "subsystem"

_TYPE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")

_types: dict[str, BlockType] = {}
_by_factory: dict[Any, str] = {}
_runners: dict[str, RunnerEntry] = {}
_current_origin = "user"


def current_origin() -> str:
    """Who is registering right now: ``"user"``, ``"blocksim"`` or ``"plugin <name> (...)"``."""
    return _current_origin


@contextmanager
def _registering_as(origin: str) -> Iterator[None]:
    global _current_origin
    _current_origin = origin
    try:
        yield
    finally:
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
    params, var_kw = signature_schema(factory)
    bt = BlockType(name, factory, doc if doc is not None else _first_line(factory.__doc__),
                   params, var_kw, _current_origin)
    _types[name] = bt
    _by_factory.setdefault(factory, name)
    if isinstance(factory, type) and "registry_name" not in factory.__dict__:
        # Block.type_name reads this: blocks show (and files write) their registered name.
        factory.registry_name = name
    return bt


def register_runner(name: str, fn: Callable[..., int], *, doc: str | None = None,
                    replace: bool = False,
                    options: Mapping[str, RunOption] | None = None) -> RunnerEntry:
    """Register a scenario runner a diagram file can select with ``[run] runner = name``.

    ``fn(spec, out_dir, *, overrides, param_set, t_end, progress) -> int`` (see
    :class:`Runner`). ``options`` declares the ``[run]`` options it reads (``{name:
    RunOption}``): ``blocksim check`` and ``run`` then refuse unknown keys and values of the
    wrong kind, and ``spec.runner_options()`` gives the checked values with defaults. Without
    it every key is handed over unchecked.
    """
    if options is not None:
        if not isinstance(options, Mapping) or not all(
                isinstance(k, str) and isinstance(o, RunOption) for k, o in options.items()):
            raise DiagramError(f"runner {name!r}: options must map names to RunOption")
        if "runner" in options:
            raise DiagramError(f"runner {name!r}: 'runner' is not an option name")
    if not isinstance(name, str) or not _TYPE_NAME.fullmatch(name):
        raise DiagramError(f"runner name {name!r} is not an identifier (dots allowed)")
    if not callable(fn):
        raise DiagramError(f"runner {name!r}: {fn!r} is not callable")
    old = _runners.get(name)
    if old is not None and old.fn is not fn and not replace:
        raise DiagramError(f"runner {name!r} is already registered (by {old.origin}); pass "
                           "replace=True to override")
    entry = RunnerEntry(name, fn, doc if doc is not None else _first_line(fn.__doc__),
                        _current_origin, None if options is None else dict(options))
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


#: The ``blocksim.blocks`` entry points, loaded lazily by the look-ups below.
plugin_loader = PluginLoader(ENTRY_POINT_GROUP, Registrar, _registering_as)


def load_plugins(*, force: bool = False) -> dict[str, str]:
    """Load the ``blocksim.blocks`` entry points (once); returns the plugin errors."""
    return plugin_loader.load(force=force)


def plugin_errors() -> dict[str, str]:
    """Plugins that failed to load: ``"name (module:attr)" -> "ErrorType: message"``."""
    load_plugins()
    return dict(plugin_loader.errors)


def get_block_type(name: str) -> BlockType:
    """The registered type ``name``; unknown names raise :class:`DiagramError` with hints."""
    if not isinstance(name, str):
        raise DiagramError(f"block type must be a string, got {describe_value(name)}")
    if name not in _types:
        load_plugins()
    if name not in _types:
        close = [n for n in _types if n.lower() == name.lower()]
        hint = f" (did you mean '{close[0]}'?)" if close else suggest(name, _types)
        raise DiagramError(f"unknown block type {name!r}{hint}{plugin_loader.note()}")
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
        raise DiagramError(f"runner must be a string, got {describe_value(name)}")
    if name not in _runners:
        load_plugins()
    if name not in _runners:
        hint = suggest(name, _runners) or (" (no runner is registered; packages register "
                                           "theirs with blocksim.files.register_runner)")
        raise DiagramError(f"unknown runner {name!r}{hint}{plugin_loader.note()}")
    return _runners[name]


def runners() -> dict[str, RunnerEntry]:
    """All registered runners (plugins loaded), by name."""
    load_plugins()
    return dict(sorted(_runners.items()))


def _register_builtins() -> None:
    from blocksim.library import FILE_BLOCKS

    with _registering_as("blocksim"):
        # Function is deliberately absent: its parameters are Python callables, which a file
        # cannot (and must not) supply.
        for cls in FILE_BLOCKS:
            register_block_type(cls.__name__, cls)


_register_builtins()

__all__ = ["ENTRY_POINT_GROUP", "SUBSYSTEM", "BlockType", "ParamSpec", "ParameterError",
           "Registrar", "RunOption", "Runner", "RunnerEntry", "block_types", "current_origin",
           "get_block_type", "get_runner", "load_plugins", "plugin_errors", "plugin_loader",
           "register_block_type", "register_runner", "runners", "type_name_of"]
