"""Reading diagram files (TOML): :func:`load_diagram` and the :class:`DiagramFile` spec.

The format is described in ``docs/diagram-format.md``. In short::

    wires = ["ref.y -> err.u1", "plant.y -> err.u2", "err.y -> kp.u", "kp.y -> plant.u"]

    [diagram]
    name = "servo"

    [parameters]
    Kp = 2.0

    [parameter_sets.aggressive]
    Kp = 8.0

    [blocks.ref]
    type = "Step"
    t_step = 1.0

    [blocks.kp]
    type = "Gain"
    k = "${Kp}"
    ...

    [solver]
    method = "rk4"
    dt = 1e-3
    t_end = 10.0

Everything is checked before anything is built, and every mistake is a
:class:`~blocksim.io.errors.DiagramFileError` (a :class:`~blocksim.errors.DiagramError`) whose
message starts with the file, the table or wire and the line. Nothing in a file is evaluated as
Python: values are TOML data, ``${name}`` references are looked up in ``[parameters]``,
expressions go through the whitelisted grammar of :mod:`blocksim.expr`.
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..block import Block
from ..compile import CompiledModel
from ..diagram import Diagram
from ..errors import DiagramError, suggest
from ..solvers import FIXED_STEP, SOLVERS
from . import registry
from .errors import DiagramFileError, relocate

#: Version of the file format this loader reads (``[diagram] format = 1``).
FORMAT_VERSION = 1

_TOP_KEYS = ("wires", "diagram", "parameters", "parameter_sets", "blocks", "inputs", "outputs",
             "subsystems", "solver", "log", "layout", "run")
_DEF_KEYS = ("description", "wires", "parameters", "blocks", "inputs", "outputs", "layout")
_DIAGRAM_KEYS = ("name", "description", "format")
_SOLVER_KEYS = ("method", "dt", "rtol", "atol", "max_step", "t_start", "t_end", "breakpoints",
                "log_dt")
_SUBSYSTEM_KEYS = ("type", "file", "use", "parameters", "parameter_set")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_FULL_REF = re.compile(r"^\$\{\s*([A-Za-z_][A-Za-z0-9_]*)\s*\}$")
_ANY_REF = re.compile(r"\$\$\{|\$\{([^}]*)\}|\$\{")

_WIRES_HINT = ("; TOML puts every key after a [table] header into that table, so the "
               "top-level 'wires = [...]' must come before the first [table] header of the file")


# -- locations --------------------------------------------------------------------------------
def _key_pattern(k: str) -> str:
    e = re.escape(k)
    return rf"(?:{e}|\"{e}\"|'{e}')"


class _Lines:
    """Finds the line of a table header, a key or a string in the raw text (best effort)."""

    def __init__(self, text: str):
        self.lines = text.splitlines()
        self._headers: list[int] = [i for i, ln in enumerate(self.lines)
                                    if re.match(r"^\s*\[", ln)]

    def header(self, path: tuple[str, ...]) -> int | None:
        """0-based index of the line ``[a.b.c]`` (or ``[[a.b.c]]``)."""
        if not path:
            return None
        pat = re.compile(r"^\s*\[\[?\s*" + r"\s*\.\s*".join(_key_pattern(p) for p in path)
                         + r"\s*\]")
        for i in self._headers:
            if pat.match(self.lines[i]):
                return i
        return None

    def key(self, path: tuple[str, ...], key: str) -> int | None:
        """0-based line of ``key = ...`` inside table ``path`` (top level when empty)."""
        start = -1 if not path else self.header(path)
        if start is None:
            # The table may be written inline (``kp = { type = "Gain" }``) or with dotted keys.
            if len(path) >= 1:
                return self.key(path[:-1], path[-1])
            return None
        end = next((h for h in self._headers if h > start), len(self.lines))
        pat = re.compile(r"^\s*" + _key_pattern(key) + r"\s*[=.]")
        for i in range(start + 1, end):
            if pat.match(self.lines[i]):
                return i
        return start if start >= 0 else None

    def string(self, s: str, nth: int = 0, after: int | None = None) -> int | None:
        """0-based line of the ``nth`` occurrence of the quoted string ``s``."""
        needles = [f'"{_toml_escape(s)}"', f"'{s}'"]
        seen = 0
        for i, ln in enumerate(self.lines):
            if after is not None and i < after:
                continue
            for nd in needles:
                seen += ln.count(nd)
                if seen > nth:
                    return i
        return None


def _toml_escape(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"')


def _table_name(path: tuple[str, ...]) -> str:
    return "[" + ".".join(p if _IDENT.fullmatch(p) else f'"{p}"' for p in path) + "]"


@dataclass
class _Ctx:
    """Where we are: a file (source text, lines, directory)."""

    source: str
    lines: _Lines
    base_dir: Path

    def line(self, path: tuple[str, ...], key: str | None = None) -> int | None:
        i = self.lines.key(path, key) if key is not None else self.lines.header(path)
        if i is None and key is not None:
            i = self.lines.header(path)
        return None if i is None else i + 1

    def where(self, path: tuple[str, ...] = (), key: str | None = None,
              line: int | None = None) -> tuple[str, int | None]:
        ln = line if line is not None else (self.line(path, key) if path or key else None)
        parts = [self.source]
        label = _table_name(path) if path else ""
        if label:
            parts.append(label + (f" (line {ln})" if ln else ""))
        elif ln:
            parts.append(f"line {ln}")
        return ": ".join(parts), ln

    def error(self, msg: str, path: tuple[str, ...] = (), key: str | None = None,
              line: int | None = None) -> DiagramFileError:
        loc, ln = self.where(path, key, line)
        return DiagramFileError(f"{loc}: {msg}", file=self.source, line=ln)

    def wrap(self, err: DiagramError, path: tuple[str, ...] = (), key: str | None = None,
             line: int | None = None) -> DiagramFileError:
        if isinstance(err, DiagramFileError):
            return err
        loc, ln = self.where(path, key, line)
        return relocate(err, loc, file=self.source, line=ln)


# -- solver settings --------------------------------------------------------------------------
@dataclass
class SolverSettings:
    """The ``[solver]`` table: method, step or tolerances, horizon, breakpoints, log interval."""

    method: str = "rk4"
    dt: float = 1e-3
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float = math.inf
    t_start: float = 0.0
    t_end: float | None = None
    breakpoints: list[float] = field(default_factory=list)
    log_dt: float | None = None

    def simulate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`blocksim.simulate` (everything but ``t_end``)."""
        kw: dict[str, Any] = {"solver": self.method, "t_start": self.t_start,
                              "breakpoints": list(self.breakpoints), "log_dt": self.log_dt}
        if self.method in FIXED_STEP:
            kw["dt"] = self.dt
        else:
            kw.update(rtol=self.rtol, atol=self.atol, max_step=self.max_step)
        return kw

    def describe(self) -> str:
        """``rk4, dt = 0.001`` or ``RK45, rtol = 1e-06, atol = 1e-08``."""
        if self.method in FIXED_STEP:
            return f"{self.method}, dt = {self.dt:g}"
        return f"{self.method}, rtol = {self.rtol:g}, atol = {self.atol:g}"


def _check_solver(table: Mapping[str, Any], ctx: _Ctx, path: tuple[str, ...]) -> SolverSettings:
    s = SolverSettings()
    for key, v in table.items():
        if key not in _SOLVER_KEYS:
            hint = _WIRES_HINT if key == "wires" else ""
            raise ctx.error(f"unknown solver setting {key!r}" + suggest(key, _SOLVER_KEYS)
                            + hint, path, key)
        if key == "method":
            if not isinstance(v, str) or v not in SOLVERS:
                got = repr(v) if isinstance(v, str) else registry._describe_value(v)
                hint = suggest(v, SOLVERS) if isinstance(v, str) else ""
                raise ctx.error(f"unknown solver method {got}{hint}; choose one of "
                                f"{', '.join(SOLVERS)}", path, key)
            s.method = v
        elif key == "breakpoints":
            if not isinstance(v, list) or not all(_is_number(b) and math.isfinite(b) for b in v):
                raise ctx.error("breakpoints must be a list of finite numbers (times in s), got "
                                + registry._describe_value(v), path, key)
            s.breakpoints = [float(b) for b in v]
        else:
            if not _is_number(v):
                raise ctx.error(f"{key} must be a number, got {registry._describe_value(v)}",
                                path, key)
            v = float(v)
            if key in ("dt", "rtol", "atol", "max_step", "log_dt") and not v > 0:
                raise ctx.error(f"{key} must be positive, got {v!r}", path, key)
            if key in ("dt", "rtol", "atol", "log_dt", "t_start", "t_end") and not math.isfinite(v):
                raise ctx.error(f"{key} must be finite, got {v!r}", path, key)
            setattr(s, key, v)
    if s.t_end is not None and not s.t_end > s.t_start:
        raise ctx.error(f"t_end ({s.t_end!r}) must be greater than t_start ({s.t_start!r})",
                        path, "t_end")
    return s


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# -- parameter references -----------------------------------------------------------------------
class _Scope:
    """Resolved ``[parameters]`` of one definition, and the ``${name}`` substitution."""

    def __init__(self, values: Mapping[str, Any], ctx: _Ctx):
        self.values = dict(values)
        self.ctx = ctx

    def resolve(self, v: Any, path: tuple[str, ...], key: str | None) -> Any:
        if isinstance(v, str):
            return self._string(v, path, key)
        if isinstance(v, list):
            return [self.resolve(x, path, key) for x in v]
        if isinstance(v, dict):
            return {k: self.resolve(x, path, key) for k, x in v.items()}
        return v

    def _lookup(self, name: str, path: tuple[str, ...], key: str | None) -> Any:
        if name not in self.values:
            known = ", ".join(sorted(self.values)) or "none are defined"
            raise self.ctx.error(f"undefined parameter reference '${{{name}}}'"
                                 + suggest(name, self.values)
                                 + f"; [parameters] defines: {known}", path, key)
        return copy.deepcopy(self.values[name])

    def _string(self, s: str, path: tuple[str, ...], key: str | None) -> Any:
        m = _FULL_REF.fullmatch(s)
        if m:
            # A whole-string reference keeps the parameter's type (a number stays a number).
            return self._lookup(m.group(1), path, key)
        if "${" not in s:
            return s

        def sub(m: re.Match) -> str:
            text = m.group(0)
            if text == "$${":
                return "${"
            inner = m.group(1)
            if inner is None:
                raise self.ctx.error(f"unterminated parameter reference in {s!r}: write "
                                     "'${name}' (or '$${' for a literal '${')", path, key)
            name = inner.strip()
            if not _IDENT.fullmatch(name):
                raise self.ctx.error(f"bad parameter reference '${{{inner}}}' in {s!r}: only "
                                     "'${name}' with a parameter name is allowed (nothing is "
                                     "evaluated)", path, key)
            v = self._lookup(name, path, key)
            if isinstance(v, bool):
                return "true" if v else "false"
            if isinstance(v, (int, float, str)):
                return repr(v) if isinstance(v, float) else str(v)
            raise self.ctx.error(f"'${{{name}}}' is {registry._describe_value(v)} and cannot "
                                 f"be inserted into the string {s!r}; use it as the whole "
                                 "value instead", path, key)

        return _ANY_REF.sub(sub, s)


def _resolve_parameters(raw: Mapping[str, Any], ctx: _Ctx, path: tuple[str, ...]) -> dict:
    """Resolve references between parameters (``b = "${a}"``), refusing cycles."""
    done: dict[str, Any] = {}
    active: list[str] = []

    def get(name: str) -> Any:
        if name in done:
            return done[name]
        if name in active:
            ring = " -> ".join([*active[active.index(name):], name])
            raise ctx.error(f"parameters refer to each other in a cycle: {ring}", path, name)
        active.append(name)
        value = _ParamResolver(raw, get, ctx).resolve(raw[name], path, name)
        active.pop()
        done[name] = value
        return value

    for name in raw:
        get(name)
    return done


class _ParamResolver(_Scope):
    """A scope whose look-ups resolve other parameters on demand."""

    def __init__(self, raw: Mapping[str, Any], get: Any, ctx: _Ctx):
        super().__init__(raw, ctx)
        self._get = get

    def _lookup(self, name: str, path: tuple[str, ...], key: str | None) -> Any:
        if name not in self.values:
            super()._lookup(name, path, key)
        return copy.deepcopy(self._get(name))


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as TOML (``2``, ``1.5e-3``, ``[1, 2]``, ``"str"``, ``true``).

    A bare word that is not TOML (``rk4``) is taken as a string. Nothing is evaluated.
    """
    try:
        doc = tomllib.loads(f"x = {text}")
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-]*", text.strip()):
            return text.strip()
        raise DiagramError(f"value {text!r} is not a TOML value (a number, true/false, a "
                           "quoted string or a [list])") from None
    if set(doc) != {"x"}:
        raise DiagramError(f"value {text!r} is not a single TOML value")
    return doc["x"]


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse ``NAME=VALUE`` (``--set``); ``NAME`` may be dotted (``kp.k``, ``ctrl.Kp``)."""
    name, eq, value = text.partition("=")
    name = name.strip()
    if not eq or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", name):
        raise DiagramError(f"--set {text!r}: expected NAME=VALUE, e.g. Kp=2.5 or kp.k=[1, 2]")
    try:
        return name, parse_value(value)
    except DiagramError as e:
        raise DiagramError(f"--set {text!r}: {e}") from None



def read_toml_text(p: Path, source: str, kind: str) -> str:
    """The UTF-8 text of a TOML file; a missing or unreadable file is a DiagramFileError.

    ``kind`` names the file in messages ("diagram", "campaign"); a missing file gets the
    nearest ``.toml`` name in its folder suggested.
    """
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        near = ""
        if p.parent.is_dir():
            near = suggest(p.name, [q.name for q in p.parent.glob("*.toml")])
        raise DiagramFileError(f"{source}: no such {kind} file{near}", file=source) from None
    except OSError as e:
        raise DiagramFileError(f"{source}: cannot read: {e.strerror or e}",
                               file=source) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise DiagramFileError(f"{source}: line {line}: not UTF-8 text ({e.reason})",
                               file=source, line=line) from None

def parse_toml_text(text: str, source: str) -> dict[str, Any]:
    """The TOML document in ``text``; a syntax error is a DiagramFileError naming the line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        line = int(m.group(1)) if m else None
        msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(e))
        at = f"line {m.group(1)}, column {m.group(2)}: " if m else ""
        raise DiagramFileError(f"{source}: {at}TOML syntax error: {msg}", file=source,
                               line=line) from None


# -- the file -------------------------------------------------------------------------------------
class DiagramFile:
    """A parsed, checked diagram file: builds its diagram for any parameter set and overrides.

    Create with :meth:`read` (a path) or :meth:`parse` (text). Attributes: ``name``,
    ``description``, ``source`` (the path as given, used in messages), ``path``, ``parameters``
    (the raw ``[parameters]`` table), ``parameter_sets``, ``log`` (signals to log), ``layout``,
    ``run`` (the ``[run]`` table: ``runner`` and its options) and ``runner`` (its name or None).
    """

    def __init__(self, doc: dict[str, Any], text: str, source: str, base_dir: Path,
                 path: Path | None = None):
        self.doc = doc
        self.text = text
        self.source = source
        self.path = path
        self.base_dir = base_dir
        self._ctx = _Ctx(source, _Lines(text), base_dir)
        self._solver_changes: dict[str, Any] = {}
        self._check_structure()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def read(cls, path: str | os.PathLike, *, source: str | None = None) -> DiagramFile:
        """Read and check ``path``; raises :class:`DiagramFileError`.

        ``source`` is how messages name the file (default: ``path`` as given).
        """
        p = Path(path)
        source = source or os.fspath(path)
        text = read_toml_text(p, source, "diagram")
        return cls.parse(text, source=source, base_dir=p.parent, path=p)

    @classmethod
    def parse(cls, text: str, *, source: str = "<string>", base_dir: str | os.PathLike = ".",
              path: Path | None = None) -> DiagramFile:
        """Parse diagram-file ``text``; relative subsystem paths are taken from ``base_dir``."""
        doc = parse_toml_text(text, source)
        return cls(doc, text, source, Path(base_dir), path)

    def with_solver(self, **changes: Any) -> DiagramFile:
        """A copy whose solver settings have ``changes`` (``method``, ``dt``, ``t_end``...)."""
        new = copy.copy(self)
        new._solver_changes = {**self._solver_changes,
                               **{k: v for k, v in changes.items() if v is not None}}
        new.solver_settings()
        return new

    # -- structure checks (no building) ---------------------------------------------------------
    def _check_structure(self) -> None:
        doc, ctx = self.doc, self._ctx
        for key in doc:
            if key not in _TOP_KEYS:
                raise ctx.error(f"unknown top-level table or key {key!r}" + suggest(key, _TOP_KEYS)
                                + f"; known: {', '.join(_TOP_KEYS)}",
                                (key,) if isinstance(doc[key], dict) else (), None if isinstance(
                                    doc[key], dict) else key)
        for key in ("diagram", "parameters", "parameter_sets", "blocks", "inputs", "outputs",
                    "subsystems", "solver", "log", "layout", "run"):
            if key in doc and not isinstance(doc[key], dict):
                raise ctx.error(f"'{key}' must be a table ([{key}]), got "
                                f"{registry._describe_value(doc[key])}", (), key)
        dia = doc.get("diagram", {})
        for key in dia:
            if key not in _DIAGRAM_KEYS:
                hint = _WIRES_HINT if key == "wires" else ""
                raise ctx.error(f"unknown key {key!r}" + suggest(key, _DIAGRAM_KEYS) + hint,
                                ("diagram",), key)
        default_name = Path(self.source).stem if self.source != "<string>" else "diagram"
        default_name = re.sub(r"\W", "_", default_name) or "diagram"
        self.name = dia.get("name", default_name)
        if not isinstance(self.name, str) or not self.name.strip():
            raise ctx.error("name must be a non-empty string", ("diagram",), "name")
        self.description = dia.get("description", "")
        if not isinstance(self.description, str):
            raise ctx.error("description must be a string", ("diagram",), "description")
        fmt = dia.get("format", FORMAT_VERSION)
        if not isinstance(fmt, int) or isinstance(fmt, bool) or fmt < 1:
            raise ctx.error("format must be a positive integer", ("diagram",), "format")
        if fmt > FORMAT_VERSION:
            raise ctx.error(f"format {fmt} is newer than this blocksim reads ({FORMAT_VERSION})",
                            ("diagram",), "format")

        self.parameters = dict(doc.get("parameters", {}))
        _check_param_table(self.parameters, ctx, ("parameters",))
        self.parameter_sets: dict[str, dict[str, Any]] = {}
        for sname, table in doc.get("parameter_sets", {}).items():
            path = ("parameter_sets", sname)
            if not isinstance(table, dict):
                raise ctx.error(f"parameter set {sname!r} must be a table", path)
            for k in table:
                if k not in self.parameters:
                    hint = _WIRES_HINT if k == "wires" else ""
                    raise ctx.error(f"parameter set {sname!r} sets {k!r}, which [parameters] "
                                    "does not define" + suggest(k, self.parameters) + hint,
                                    path, k)
            self.parameter_sets[sname] = dict(table)

        self.subsystems = doc.get("subsystems", {})
        for sname, table in self.subsystems.items():
            path = ("subsystems", sname)
            if not _IDENT.fullmatch(sname):
                raise ctx.error(f"subsystem name {sname!r} is not an identifier", path)
            if not isinstance(table, dict):
                raise ctx.error(f"subsystem {sname!r} must be a table", path)
            for k in table:
                if k not in _DEF_KEYS:
                    raise ctx.error(f"unknown key {k!r} in subsystem definition"
                                    + suggest(k, _DEF_KEYS), path, k)
            _check_param_table(table.get("parameters", {}), ctx, (*path, "parameters"))

        self._solver_table = dict(doc.get("solver", {}))
        _check_solver(self._solver_table if not _has_refs(self._solver_table) else {}, ctx,
                      ("solver",))

        logt = doc.get("log", {})
        for k in logt:
            if k != "signals":
                hint = _WIRES_HINT if k == "wires" else ""
                raise ctx.error(f"unknown key {k!r}" + suggest(k, ["signals"]) + hint,
                                ("log",), k)
        sig = logt.get("signals", [])
        if not isinstance(sig, list) or not all(isinstance(s, str) for s in sig):
            raise ctx.error("signals must be a list of strings such as \"plant.y\"",
                            ("log",), "signals")
        self.log: list[str] = list(sig)

        self.layout: dict[str, Any] = dict(doc.get("layout", {}))
        _check_layout(self.layout, doc, ctx, ("layout",))

        self.run: dict[str, Any] = dict(doc.get("run", {}))
        self.runner: str | None = None
        if self.run:
            r = self.run.get("runner")
            if not isinstance(r, str):
                raise ctx.error("[run] needs runner = \"<registered runner name>\" (a string)",
                                ("run",), "runner")
            self.runner = r
        self.run_options = {k: v for k, v in self.run.items() if k != "runner"}

        if "wires" in doc:
            _check_wire_list(doc["wires"], ctx, ())

    # -- parameters ------------------------------------------------------------------------------
    def parameter_values(self, param_set: str | None = None,
                         overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``[parameters]`` with the named set and the (undotted) overrides applied, resolved."""
        raw = dict(self.parameters)
        if param_set is not None:
            if param_set not in self.parameter_sets:
                raise DiagramFileError(
                    f"{self.source}: unknown parameter set {param_set!r}"
                    + (suggest(param_set, self.parameter_sets)
                       or "; the file defines no [parameter_sets]"),
                    file=self.source)
            raw.update(self.parameter_sets[param_set])
        for k, v in (overrides or {}).items():
            if "." in k:
                continue
            if k not in raw:
                raise DiagramFileError(f"{self.source}: override {k!r}: [parameters] has no "
                                       f"{k!r}" + suggest(k, raw), file=self.source)
            raw[k] = v
        return _resolve_parameters(raw, self._ctx, ("parameters",))

    def solver_settings(self, param_set: str | None = None,
                        overrides: Mapping[str, Any] | None = None) -> SolverSettings:
        """The ``[solver]`` table with references resolved and :meth:`with_solver` changes."""
        table = dict(self._solver_table)
        if _has_refs(table):
            scope = _Scope(self.parameter_values(param_set, overrides), self._ctx)
            table = {k: scope.resolve(v, ("solver",), k) for k, v in table.items()}
        settings = _check_solver(table, self._ctx, ("solver",))
        if self._solver_changes:
            changed = {**table, **self._solver_changes}
            ctx = _Ctx(f"{self.source} (command-line solver settings)", _Lines(""),
                       self.base_dir)
            settings = _check_solver(changed, ctx, ())
        return settings

    # -- building ---------------------------------------------------------------------------
    def diagram(self, param_set: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> Diagram:
        """Build the :class:`Diagram` (all blocks, subsystems, wires), or raise."""
        settings = self.solver_settings(param_set, overrides)
        values = self.parameter_values(param_set, overrides)
        d = _Builder().file_diagram(self, values, dict(overrides or {}), [])
        d.meta.update(
            file=self.source, description=self.description, parameters=values,
            param_set=param_set, solver=settings, log=list(self.log), layout=self.layout,
            run=dict(self.run))
        return d

    def build(self, param_set: str | None = None,
              overrides: Mapping[str, Any] | None = None) -> CompiledModel:
        """Build and compile; also checks the ``[log]`` signals and the ``[run]`` runner."""
        return self.compile(param_set, overrides)[1]

    def _compile(self, d: Diagram) -> CompiledModel:
        try:
            model = d.build()
        except DiagramError as e:
            raise self._ctx.wrap(e) from None
        except Exception as e:  # noqa: BLE001 - a block accepted odd parameters; say which file
            raise DiagramFileError(f"{self.source}: building the model failed: "
                                   f"{type(e).__name__}: {e}", file=self.source) from e
        self.check_log(model)
        if self.runner is not None:
            self.runner_entry()
        return model

    def compile(self, param_set: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> tuple[Diagram, CompiledModel]:
        """Like :meth:`build`, returning the diagram too (for drawing, summaries)."""
        d = self.diagram(param_set, overrides)
        return d, self._compile(d)

    def check_log(self, model: CompiledModel) -> None:
        """Every ``[log] signals`` entry must name a signal of ``model``."""
        for i, s in enumerate(self.log):
            try:
                model.signal(s)
            except DiagramError as e:
                line = self._ctx.lines.string(s)
                msg = str(e).split(": ", 1)[-1]
                raise self._ctx.error(f"signal {i + 1} {s!r}: {msg}", ("log",), "signals",
                                      None if line is None else line + 1) from None

    def runner_entry(self) -> registry.RunnerEntry:
        """The registered runner named by ``[run] runner``."""
        if self.runner is None:
            raise DiagramFileError(f"{self.source}: the file has no [run] runner",
                                   file=self.source)
        try:
            return registry.get_runner(self.runner)
        except DiagramError as e:
            raise self._ctx.wrap(e, ("run",), "runner") from None

    def simulate(self, param_set: str | None = None,
                 overrides: Mapping[str, Any] | None = None, *, t_end: float | None = None,
                 progress: Any = None, **kwargs: Any):
        """Build and run with the file's solver settings (``kwargs`` go to ``simulate``)."""
        from ..simulate import simulate

        model = self.build(param_set, overrides)
        settings = self.solver_settings(param_set, overrides)
        t1 = t_end if t_end is not None else settings.t_end
        if t1 is None:
            raise DiagramFileError(f"{self.source}: no end time: set [solver] t_end or pass "
                                   "t_end / --t-end", file=self.source)
        kw = settings.simulate_kwargs()
        if self.log and "log" not in kwargs:
            kw["log"] = self.log
        kw.update(kwargs)
        return simulate(model, t1, progress=progress, **kw)

    def __repr__(self) -> str:
        return f"<DiagramFile {self.source} '{self.name}'>"


def _has_refs(table: Mapping[str, Any]) -> bool:
    return any(isinstance(v, str) and "${" in v for v in table.values())


def _check_param_table(table: Any, ctx: _Ctx, path: tuple[str, ...]) -> None:
    if not isinstance(table, dict):
        raise ctx.error("parameters must be a table", path)
    for k, v in table.items():
        if not _IDENT.fullmatch(k):
            raise ctx.error(f"parameter name {k!r} is not an identifier", path, k)
        if k == "wires":
            raise ctx.error("'wires' is not a parameter name" + _WIRES_HINT, path, k)
        try:
            registry.AnyKind().convert(v)
        except registry._Mismatch as e:
            raise ctx.error(f"parameter {k!r}: expected {e}", path, k) from None


def _check_layout(layout: dict, doc: Mapping[str, Any], ctx: _Ctx, path: tuple[str, ...]
                  ) -> None:
    names = [*doc.get("blocks", {}), *doc.get("inputs", {}), *doc.get("outputs", {})]
    for k, v in layout.items():
        if k not in names:
            hint = _WIRES_HINT if k == "wires" else ""
            raise ctx.error(f"layout names {k!r}, which is not a block, input or output of "
                            "this diagram" + suggest(k, names) + hint, path, k)
        if not (isinstance(v, list) and len(v) == 2 and all(_is_number(x) and math.isfinite(x)
                                                            for x in v)):
            raise ctx.error(f"layout position of {k!r} must be [column, row] (two numbers), got "
                            f"{registry._describe_value(v)}", path, k)


def _check_wire_list(wires: Any, ctx: _Ctx, path: tuple[str, ...]) -> None:
    if not isinstance(wires, list):
        raise ctx.error("wires must be a list of strings \"src.port -> dst.port\", got "
                        f"{registry._describe_value(wires)}", path, "wires")
    for i, w in enumerate(wires):
        if not isinstance(w, str):
            raise ctx.error(f"wire {i + 1} must be a string \"src.port -> dst.port\", got "
                            f"{registry._describe_value(w)}", path, "wires")


# -- building diagrams ----------------------------------------------------------------------------
class _Builder:
    """Builds one diagram tree; remembers the files open above (for cycles) and parsed files."""

    def __init__(self) -> None:
        self.cache: dict[Path, DiagramFile] = {}

    def file_diagram(self, f: DiagramFile, values: dict[str, Any], overrides: dict[str, Any],
                     stack: list[tuple[Path, str]]) -> Diagram:
        key = _real(f.path) if f.path is not None else None
        chain = [*stack, (key, f.source)] if key is not None else stack
        d = self.definition(f, (), f.doc, values, overrides, f.name, chain, [])
        d.source = f.source
        return d

    def definition(self, f: DiagramFile, path: tuple[str, ...], table: Mapping[str, Any],
                   values: dict[str, Any], overrides: dict[str, Any], name: str,
                   files: list[tuple[Path, str]], uses: list[str]) -> Diagram:
        """One diagram definition: the file's root (path ``()``) or ``[subsystems.<name>]``."""
        ctx = f._ctx
        scope = _Scope(values, ctx)
        d = Diagram(name)
        d.source = f.source
        blocks = table.get("blocks", {})
        if not isinstance(blocks, dict):
            raise ctx.error("blocks must be a table of [blocks.<name>] tables", path, "blocks")
        # Overrides "blk.param" / "sub.x.y" are checked against this definition's blocks.
        per_block: dict[str, dict[str, Any]] = {}
        for k, v in overrides.items():
            if "." not in k:
                continue
            head, _, rest = k.partition(".")
            if head not in blocks:
                raise ctx.error(f"override {k!r}: no block {head!r}" + suggest(head, blocks),
                                path)
            per_block.setdefault(head, {})[rest] = v
        for bname, btable in blocks.items():
            bpath = (*path, "blocks", bname)
            if not isinstance(btable, dict):
                raise ctx.error(f"block {bname!r} must be a table with a 'type' key, got "
                                f"{registry._describe_value(btable)}", bpath)
            if not _IDENT.fullmatch(bname):
                raise ctx.error(f"block name {bname!r} is not an identifier (letters, digits, "
                                "_; not starting with a digit)", bpath)
            child = self.block(f, bpath, bname, btable, scope, per_block.get(bname, {}), files,
                               uses)
            try:
                d.add(bname, child)
            except DiagramError as e:
                raise ctx.wrap(e, bpath) from None
        wires = table.get("wires", [])
        _check_wire_list(wires, ctx, path)
        wire_path = path if path else ()
        seen: dict[str, int] = {}
        wire_lines: dict[int, int | None] = {}
        start = ctx.lines.key(path, "wires")
        for i, w in enumerate(wires):
            nth = seen.get(w, 0)
            seen[w] = nth + 1
            ln = ctx.lines.string(w, nth, after=start)
            wire_lines[i] = None if ln is None else ln + 1
            label = f"{_table_name(wire_path) + ' ' if wire_path else ''}wire {i + 1}"
            loc = f"{f.source}: {label}" + (f" (line {wire_lines[i]})" if wire_lines[i] else "")
            try:
                d.connect(w, where=loc)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=wire_lines[i]) from None
        self.exposed(f, d, path, table, scope)
        _check_driven(d, f, path, blocks)
        layout = table.get("layout", {}) if path else f.layout
        if path:
            if not isinstance(layout, dict):
                raise ctx.error("layout must be a table", (*path, "layout"))
            _check_layout(layout, table, ctx, (*path, "layout"))
        d.meta["layout"] = layout
        return d

    def exposed(self, f: DiagramFile, d: Diagram, path: tuple[str, ...],
                table: Mapping[str, Any], scope: _Scope) -> None:
        ctx = f._ctx
        ins = table.get("inputs", {})
        outs = table.get("outputs", {})
        for key, val in (("inputs", ins), ("outputs", outs)):
            if not isinstance(val, dict):
                raise ctx.error(f"{key} must be a table of names", path, key)
        for name, targets in ins.items():
            ipath = (*path, "inputs")
            if isinstance(targets, str):
                targets = [targets]
            if not isinstance(targets, list) or not targets or not all(
                    isinstance(t, str) for t in targets):
                hint = _WIRES_HINT if name == "wires" else ""
                raise ctx.error(f"input {name!r} must be an endpoint \"blk.port\" or a list of "
                                f"them, got {registry._describe_value(targets)}{hint}",
                                ipath, name)
            if not path and name in d.blocks:
                raise ctx.error(f"input {name!r} has the same name as a block", ipath, name)
            loc, ln = ctx.where(ipath, name)
            try:
                d.expose_input(name, targets)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=ln) from None
        for name, src in outs.items():
            opath = (*path, "outputs")
            if not isinstance(src, str):
                hint = _WIRES_HINT if name == "wires" else ""
                raise ctx.error(f"output {name!r} must be one endpoint \"blk.port\", got "
                                f"{registry._describe_value(src)}{hint}", opath, name)
            loc, ln = ctx.where(opath, name)
            try:
                d.expose_output(name, src)
            except DiagramError as e:
                raise relocate(e, loc, file=f.source, line=ln) from None

    def block(self, f: DiagramFile, bpath: tuple[str, ...], bname: str, btable: dict,
              scope: _Scope, overrides: dict[str, Any], files: list[tuple[Path, str]],
              uses: list[str]) -> Block | Diagram:
        ctx = f._ctx
        if "type" not in btable:
            raise ctx.error(f"block {bname!r} has no 'type' (e.g. type = \"Gain\", or "
                            "type = \"subsystem\" with file = \"...\")", bpath)
        tname = btable["type"]
        if not isinstance(tname, str):
            raise ctx.error(f"type must be a string, got {registry._describe_value(tname)}",
                            bpath, "type")
        if tname == registry.SUBSYSTEM:
            return self.subsystem(f, bpath, bname, btable, scope, overrides, files, uses)
        try:
            bt = registry.get_block_type(tname)
        except DiagramError as e:
            raise ctx.wrap(e, bpath, "type") from None
        params = {k: v for k, v in btable.items() if k != "type"}
        for k, v in overrides.items():
            if "." in k or (k not in bt.params and not bt.var_keyword):
                raise ctx.error(f"override '{bname}.{k}': {bt.name} block {bname!r} has no "
                                f"parameter {k!r}" + suggest(k, bt.params), bpath)
            params[k] = v
        if "wires" in params and "wires" not in bt.params and not bt.var_keyword:
            raise ctx.error(f"{bt.name} has no parameter 'wires'" + _WIRES_HINT, bpath, "wires")
        resolved = {k: scope.resolve(v, bpath, k) for k, v in params.items()}
        head = f"block {bname!r} ({bt.name})"
        try:
            bt.convert(resolved)
        except registry.ParameterError as e:
            key = e.param if e.param in resolved else None
            raise ctx.error(f"{head}: {e.detail}", bpath, key) from None
        loc, ln = ctx.where(bpath)
        try:
            obj = bt.create(resolved, f"{loc}: {head}")
        except DiagramError as e:
            raise relocate(e, f"{loc}: {head}", file=f.source, line=ln) from None
        if isinstance(obj, Diagram):
            obj.meta.setdefault("block_type", {"type": bt.name, "params": resolved})
        return obj

    def subsystem(self, f: DiagramFile, bpath: tuple[str, ...], bname: str, btable: dict,
                  scope: _Scope, overrides: dict[str, Any], files: list[tuple[Path, str]],
                  uses: list[str]) -> Diagram:
        ctx = f._ctx
        for k in btable:
            if k not in _SUBSYSTEM_KEYS:
                hint = _WIRES_HINT if k == "wires" else ""
                raise ctx.error(f"unknown key {k!r} for a subsystem" + suggest(k, _SUBSYSTEM_KEYS)
                                + f"; a subsystem block has: {', '.join(_SUBSYSTEM_KEYS)}"
                                + hint, bpath, k)
        has_file, has_use = "file" in btable, "use" in btable
        if has_file == has_use:
            raise ctx.error(f"subsystem {bname!r} needs exactly one of file = \"path.toml\" or "
                            "use = \"<name of a [subsystems.<name>] table>\"", bpath)
        given = btable.get("parameters", {})
        if not isinstance(given, dict):
            raise ctx.error("parameters must be a table, e.g. parameters = { Kp = 2.0 }",
                            bpath, "parameters")
        given = {k: scope.resolve(v, bpath, "parameters") for k, v in given.items()}
        pset = btable.get("parameter_set")
        if pset is not None and not isinstance(pset, str):
            raise ctx.error("parameter_set must be a string", bpath, "parameter_set")
        # Overrides from outside: undotted ones set the subsystem's parameters, dotted ones go
        # further down.
        down = {k: v for k, v in overrides.items() if "." in k}
        given.update({k: v for k, v in overrides.items() if "." not in k})
        if has_use:
            return self.inline(f, bpath, bname, btable["use"], given, pset, down, files, uses)
        ref = btable["file"]
        if not isinstance(ref, str) or not ref.strip():
            raise ctx.error("file must be a path string relative to this file", bpath, "file")
        target = f.base_dir / ref
        src = os.path.normpath(os.path.join(os.path.dirname(f.source), ref)) if (
            f.source != "<string>") else os.fspath(target)
        real = _real(target)
        chain_paths = [p for p, _ in files]
        if real in chain_paths:
            names = [s for _, s in files] + [src]
            raise ctx.error("cycle of subsystem files: " + " -> ".join(names), bpath, "file")
        if not target.is_file():
            near = ""
            if target.parent.is_dir():
                near = suggest(target.name, [q.name for q in target.parent.glob("*.toml")])
            raise ctx.error(f"subsystem file {ref!r} not found (looked for {src}){near}",
                            bpath, "file")
        note = f" (subsystem {bname!r} from {f.source}, line {ctx.line(bpath) or '?'})"
        try:
            sub = self.cache.get(real)
            if sub is None:
                sub = DiagramFile.read(target, source=src)
                self.cache[real] = sub
            unknown = [k for k in given if k not in sub.parameters]
            if unknown:
                k = unknown[0]
                raise ctx.error(f"subsystem file {src} has no parameter {k!r}"
                                + suggest(k, sub.parameters)
                                + f"; its [parameters] are: {', '.join(sub.parameters) or 'none'}",
                                bpath, "parameters")
            try:
                values = sub.parameter_values(pset, given)
            except DiagramFileError as e:
                if pset is not None and "unknown parameter set" in str(e):
                    raise ctx.error(str(e), bpath, "parameter_set") from None
                raise
            d = self.file_diagram(sub, values, down, files)
        except DiagramFileError as e:
            if e.file != f.source and note not in str(e):
                raise DiagramFileError(f"{e}{note}", file=e.file, line=e.line) from None
            raise
        d.meta.update(file=src, file_ref=ref, parameters=given, parameter_set=pset,
                      description=sub.description)
        return d

    def inline(self, f: DiagramFile, bpath: tuple[str, ...], bname: str, use: Any,
               given: dict[str, Any], pset: Any, down: dict[str, Any],
               files: list[tuple[Path, str]], uses: list[str]) -> Diagram:
        ctx = f._ctx
        if not isinstance(use, str):
            raise ctx.error("use must be the name of a [subsystems.<name>] table", bpath, "use")
        if use not in f.subsystems:
            raise ctx.error(f"no subsystem definition {use!r} in this file"
                            + suggest(use, f.subsystems)
                            + f"; define it as [subsystems.{use}]", bpath, "use")
        if pset is not None:
            raise ctx.error("parameter_set applies to subsystem files only", bpath,
                            "parameter_set")
        if use in uses:
            ring = " -> ".join([*uses[uses.index(use):], use])
            raise ctx.error(f"subsystem definitions use each other in a cycle: {ring}", bpath,
                            "use")
        dpath = ("subsystems", use)
        table = f.subsystems[use]
        raw = dict(table.get("parameters", {}))
        for k, v in given.items():
            if k not in raw:
                raise ctx.error(f"subsystem definition {use!r} has no parameter {k!r}"
                                + suggest(k, raw), bpath, "parameters")
            raw[k] = v
        values = _resolve_parameters(raw, ctx, (*dpath, "parameters"))
        d = self.definition(f, dpath, table, values, down, use, files, [*uses, use])
        d.meta.update(subsystem=use, parameters=given, description=table.get("description", ""))
        return d


def _real(p: Path) -> Path:
    try:
        return p.resolve()
    except OSError:
        return p.absolute()


def _elements(sel: Any, size: int) -> range | tuple[int, ...]:
    return range(size) if sel is None else sel


def _check_driven(d: Diagram, f: DiagramFile, path: tuple[str, ...], blocks: Mapping) -> None:
    """Each input element of each child is driven exactly once within this definition.

    The engine checks this too, on the flattened model; checking here, per file, is what lets
    the message point at the file, table and line of the block (and of both wires).
    """
    ctx = f._ctx
    driven: dict[tuple[str, str, int], str] = {}
    for w in d.wires:
        port = d.blocks[w.dst.block].input_ports[w.dst.port]
        for e in _elements(w.dst.sel, port.size):
            k = (w.dst.block, w.dst.port, e)
            if k in driven:
                sel = "" if port.size == 1 else f"[{e}]"
                raise DiagramFileError(f"{w.where}: input {w.dst.block}.{w.dst.port}{sel} is "
                                       f"driven twice: by {driven[k]} and by wire '{w}'",
                                       file=f.source)
            driven[k] = f"wire '{w}' ({w.where.split(': ', 1)[-1]})"
    for name, exp in d.exposed_inputs.items():
        for ep in exp.targets:
            port = d.blocks[ep.block].input_ports[ep.port]
            for e in _elements(ep.sel, port.size):
                k = (ep.block, ep.port, e)
                loc, ln = ctx.where((*path, "inputs"), name)
                if k in driven:
                    sel = "" if port.size == 1 else f"[{e}]"
                    raise DiagramFileError(f"{loc}: input {ep.block}.{ep.port}{sel} is driven "
                                           f"twice: by {driven[k]} and by exposed input "
                                           f"{name!r}", file=f.source, line=ln)
                driven[k] = f"exposed input {name!r}"
    missing: list[str] = []
    first_line: int | None = None
    for bname, child in d.blocks.items():
        for pname, port in child.input_ports.items():
            free = [e for e in range(port.size) if (bname, pname, e) not in driven]
            if not free:
                continue
            ln = ctx.line((*path, "blocks", bname))
            first_line = first_line or ln
            sel = "" if len(free) == port.size else "[" + ",".join(map(str, free)) + "]"
            kind = (registry.type_name_of(child) or type(child).__name__
                    if isinstance(child, Block) else "subsystem")
            missing.append(f"{bname}.{pname}{sel} (block {bname!r}, {kind}"
                           + (f", line {ln}" if ln else "") + ")")
    if missing:
        what = "input is" if len(missing) == 1 else "inputs are"
        where = f"{f.source}: {_table_name(path) + ': ' if path else ''}"
        raise DiagramFileError(f"{where}unconnected {what} not driven by any wire: "
                               + "; ".join(missing)
                               + ". Add a wire such as \"src.y -> "
                               + missing[0].split(" ")[0].split("[")[0]
                               + "\", or list the port in [inputs]",
                               file=f.source, line=first_line)


# -- functions ----------------------------------------------------------------------------------
def load_file(path: str | os.PathLike) -> DiagramFile:
    """Read and check a diagram file (nothing is built yet); see :class:`DiagramFile`."""
    return DiagramFile.read(path)


def load_diagram(path: str | os.PathLike, *, param_set: str | None = None,
                 overrides: Mapping[str, Any] | None = None) -> Diagram:
    """Read ``path`` and build its :class:`Diagram`.

    Args:
        param_set: name of a ``[parameter_sets.<name>]`` table to apply over ``[parameters]``.
        overrides: ``{"Kp": 2.0}`` sets a ``[parameters]`` value; a dotted name sets a block
            parameter (``"kp.k"``) or a subsystem's parameter (``"ctrl.Kp"``, ``"ctrl.kp.k"``).

    The solver settings, logging list, layout and parameters are in ``diagram.meta``.
    Raises :class:`~blocksim.io.errors.DiagramFileError` for any mistake in the file(s).
    """
    return DiagramFile.read(path).diagram(param_set, overrides)


def loads_diagram(text: str, *, param_set: str | None = None,
                  overrides: Mapping[str, Any] | None = None, source: str = "<string>",
                  base_dir: str | os.PathLike = ".") -> Diagram:
    """Like :func:`load_diagram`, from the text of a file."""
    return DiagramFile.parse(text, source=source, base_dir=base_dir).diagram(param_set,
                                                                             overrides)


__all__ = ["DiagramFile", "SolverSettings", "load_diagram", "load_file", "loads_diagram",
           "parse_assignment", "parse_value"]
