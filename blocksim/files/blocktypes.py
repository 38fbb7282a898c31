"""Block types and runners as registered: a factory with the parameter schema of its signature.

:class:`BlockType` checks a file's values against the schema (:meth:`BlockType.convert`) and
calls the factory (:meth:`BlockType.create`); :func:`signature_schema` reads the schema from a
Block subclass or a factory function. :class:`RunnerEntry` is a registered scenario runner,
with the schema of its ``[run]`` options (:class:`RunOption`).
"""

from __future__ import annotations

import inspect
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from blocksim.errors import DiagramError, suggest
from blocksim.expr import ExpressionError
from blocksim.files.kinds import (
    AnyKind,
    Kind,
    Mismatch,
    describe_value,
    kind_of_annotation,
    kind_of_default,
)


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
                    except Mismatch as e:
                        raise ParameterError(where, key, f"parameter {key!r}: expected {e}"
                                             ) from None
                    continue
                known = ", ".join(self.params) or "none"
                raise ParameterError(where, key, f"{self.name} has no parameter {key!r}"
                                     + suggest(key, self.params, list_known=False)
                                     + f"; its parameters are: {known}")
            try:
                out[key] = spec.kind.convert(v)
            except Mismatch as e:
                raise ParameterError(where, key, f"parameter {key!r}: expected {e}, got "
                                     f"{describe_value(v)}") from None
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
        from blocksim.model.block import Block
        from blocksim.model.diagram import Diagram

        if not isinstance(obj, (Block, Diagram)):
            raise DiagramError(f"{where}: the factory of block type {self.name!r} returned a "
                               f"{type(obj).__name__}, not a Block or Diagram")
        return obj


def signature_schema(factory: Callable[..., Any]) -> tuple[dict[str, ParamSpec], bool]:
    """The parameters of ``factory`` (a Block subclass: its ``__init__``) and whether it
    takes ``**kwargs``."""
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


class Runner(Protocol):
    """A scenario runner: ``fn(spec, out_dir, *, overrides, param_set, t_end, progress) -> int``.

    ``spec`` is the :class:`~blocksim.files.loader.DiagramFile` named on the command line (it builds
    the diagram with any parameter set and overrides), ``out_dir`` the output directory (created
    before the call), ``overrides`` the ``--set`` values (``{"name": value}``), ``param_set`` the
    ``--param-set`` name or ``None``, ``t_end`` the ``--t-end`` value or ``None`` (use the
    file's), ``progress`` a callable taking the simulated time for a progress bar, or ``None``.
    The return value is the process exit code (0 ok, 1 simulation failure, 2 bad input).
    """

    def __call__(self, spec: Any, out_dir: Any, *, overrides: Mapping[str, Any],
                 param_set: str | None, t_end: float | None,
                 progress: Callable[[float], None] | None) -> int: ...


@dataclass(frozen=True)
class RunOption:
    """One option of a runner's ``[run]`` table: what it accepts and its default.

    ``kind`` checks and normalises the value (:mod:`blocksim.files.kinds`); ``check``, if
    given, is a further test of the converted value returning a problem (``"must not be
    empty"``) or ``None``.
    """

    kind: Kind
    default: Any = None
    doc: str = ""
    check: Callable[[Any], str | None] | None = None


@dataclass
class RunnerEntry:
    """A registered runner.

    ``options`` is the schema of its ``[run]`` options (``runner`` aside): ``{name:
    RunOption}``. With a schema, an unknown key or a value of the wrong kind is refused when
    the file is checked; ``None`` (a runner that declares none) hands every key to the runner
    unchecked.
    """

    name: str
    fn: Callable[..., int]
    doc: str = ""
    origin: str = "user"
    options: Mapping[str, RunOption] | None = None

    def check_options(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """``values`` checked against :attr:`options`, defaults filled in; raises
        :class:`ParameterError` naming the key (``param``)."""
        if self.options is None:
            return dict(values)
        out: dict[str, Any] = {}
        for key, v in values.items():
            opt = self.options.get(key)
            if opt is None:
                known = ", ".join(self.options) or "none"
                raise ParameterError("", key, f"runner {self.name!r} has no option {key!r}"
                                     + suggest(key, self.options, list_known=False)
                                     + "; its options are: "
                                     f"{known}")
            try:
                out[key] = opt.kind.convert(v)
            except Mismatch as e:
                raise ParameterError("", key, f"option {key!r} of runner {self.name!r}: "
                                     f"expected {e}, got {describe_value(v)}") from None
            problem = opt.check(out[key]) if opt.check is not None else None
            if problem:
                raise ParameterError("", key, f"option {key!r} of runner {self.name!r} "
                                     f"{problem}")
        for key, opt in self.options.items():
            out.setdefault(key, opt.default)
        return out

    def describe_options(self) -> list[str]:
        """One line per declared option: name, kind, default and meaning."""
        return [f"  {k}: {o.kind} (default {o.default!r}){': ' + o.doc if o.doc else ''}"
                for k, o in (self.options or {}).items()]
