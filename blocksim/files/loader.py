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
:class:`~blocksim.files.errors.DiagramFileError` (a :class:`~blocksim.errors.DiagramError`) whose
message starts with the file, the table or wire and the line. Nothing in a file is evaluated as
Python: values are TOML data, ``${name}`` references are looked up in ``[parameters]``,
expressions go through the whitelisted grammar of :mod:`blocksim.expr`.

The pieces: :mod:`~blocksim.files.document` (TOML text, lines, located messages),
:mod:`~blocksim.files.schema` (tables, keys, solver settings), :mod:`~blocksim.files.references`
(``${}``), :mod:`~blocksim.files.builder` and :mod:`~blocksim.files.subsystems` (building).
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from blocksim.compile import CompiledModel
from blocksim.errors import DiagramError, suggest
from blocksim.files import registry
from blocksim.files.blocktypes import ParameterError, RunnerEntry
from blocksim.files.builder import Builder
from blocksim.files.document import (
    IDENT,
    FileContext,
    SourceLines,
    parse_assignment,
    parse_toml_text,
    parse_value,
    read_toml_text,
)
from blocksim.files.errors import DiagramFileError
from blocksim.files.kinds import describe_value
from blocksim.files.references import Scope, resolve_parameters
from blocksim.files.schema import (
    DEF_KEYS,
    DIAGRAM_KEYS,
    FORMAT_VERSION,
    TOP_KEYS,
    WIRES_HINT,
    check_layout,
    check_param_table,
    check_solver,
    check_wire_list,
    has_refs,
)
from blocksim.files.subsystems import allowed_folders, is_inside, real_path
from blocksim.model.diagram import Diagram
from blocksim.run.settings import RunSettings


class DiagramFile:
    """A parsed, checked diagram file: builds its diagram for any parameter set and overrides.

    Create with :meth:`read` (a path) or :meth:`parse` (text). Attributes: ``name``,
    ``description``, ``source`` (the path as given, used in messages), ``path``, ``parameters``
    (the raw ``[parameters]`` table), ``parameter_sets``, ``log`` (signals to log), ``layout``,
    ``run`` (the ``[run]`` table: ``runner`` and its options) and ``runner`` (its name or None).

    Subsystem files must lie inside ``root`` (the top diagram's folder, resolved) or one of
    ``allow_paths`` (resolved folders given explicitly: ``--allow-path DIR``).
    """

    def __init__(self, doc: dict[str, Any], text: str, source: str, base_dir: Path,
                 path: Path | None = None, *, root: Path | None = None,
                 allow_paths: Sequence[str | os.PathLike] = ()):
        self.doc = doc
        self.text = text
        self.source = source
        self.path = path
        self.base_dir = base_dir
        #: The folder every file this diagram reads must stay in (resolved).
        self.root = real_path(Path(root if root is not None else base_dir))
        #: Further folders the user allowed (``--allow-path``), resolved.
        self.allow_paths: tuple[Path, ...] = allowed_folders(allow_paths)
        #: Locates messages about this file (table and line).
        self.context = FileContext(source, SourceLines(text), base_dir)
        self._solver_changes: dict[str, Any] = {}
        self._check_structure()

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def read(cls, path: str | os.PathLike, *, source: str | None = None,
             allow_paths: Sequence[str | os.PathLike] = (),
             within: str | os.PathLike | None = None) -> DiagramFile:
        """Read and check ``path``; raises :class:`DiagramFileError`.

        ``source`` is how messages name the file (default: ``path`` as given). Subsystem
        files must stay in the file's folder or ``allow_paths``. ``within``: the folder of the
        file that names this one (a campaign's): the file must lie in it or ``allow_paths``,
        and its subsystem files too.
        """
        p = Path(path)
        source = source or os.fspath(path)
        allowed = allowed_folders(allow_paths)
        root = None
        if within is not None:
            root = real_path(Path(within))
            real = real_path(p)
            if not any(is_inside(real, d) for d in (root, *allowed)):
                raise DiagramFileError(f"{source}: the diagram file is outside the folder "
                                       f"{root} of the file that names it (it resolves to "
                                       f"{real}); pass --allow-path DIR to allow it",
                                       file=source)
        text = read_toml_text(p, source, "diagram")
        doc = parse_toml_text(text, source)
        return cls(doc, text, source, p.parent, p, root=root, allow_paths=allowed)

    @classmethod
    def parse(cls, text: str, *, source: str = "<string>", base_dir: str | os.PathLike = ".",
              path: Path | None = None, allow_paths: Sequence[str | os.PathLike] = (),
              root: str | os.PathLike | None = None) -> DiagramFile:
        """Parse diagram-file ``text``; relative subsystem paths are taken from ``base_dir``,
        and must stay in ``root`` (default ``base_dir``) or ``allow_paths``."""
        doc = parse_toml_text(text, source)
        return cls(doc, text, source, Path(base_dir), path,
                   root=None if root is None else Path(root), allow_paths=allow_paths)

    def with_solver(self, **changes: Any) -> DiagramFile:
        """A copy whose solver settings have ``changes`` (``method``, ``dt``, ``t_end``...)."""
        new = copy.copy(self)
        new._solver_changes = {**self._solver_changes,
                               **{k: v for k, v in changes.items() if v is not None}}
        new.solver_settings()
        return new

    # -- structure checks (no building) ---------------------------------------------------------
    def _check_structure(self) -> None:
        doc, ctx = self.doc, self.context
        for key in doc:
            if key not in TOP_KEYS:
                raise ctx.error(f"unknown top-level table or key {key!r}"
                                + suggest(key, TOP_KEYS, list_known=False)
                                + f"; known: {', '.join(TOP_KEYS)}",
                                (key,) if isinstance(doc[key], dict) else (), None if isinstance(
                                    doc[key], dict) else key)
        for key in ("diagram", "parameters", "parameter_sets", "blocks", "inputs", "outputs",
                    "subsystems", "solver", "log", "layout", "run"):
            if key in doc and not isinstance(doc[key], dict):
                raise ctx.error(f"'{key}' must be a table ([{key}]), got "
                                f"{describe_value(doc[key])}", (), key)
        blocks = doc.get("blocks")
        if not blocks:
            what = "is empty" if not doc else "has no [blocks.<name>] tables"
            raise ctx.error(f"no blocks: the file {what}; a diagram needs at least one block "
                            "(e.g. [blocks.gain] with type = \"Gain\")",
                            ("blocks",) if blocks is not None else ())
        dia = doc.get("diagram", {})
        for key in dia:
            if key not in DIAGRAM_KEYS:
                hint = WIRES_HINT if key == "wires" else ""
                raise ctx.error(f"unknown key {key!r}" + suggest(key, DIAGRAM_KEYS) + hint,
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
        check_param_table(self.parameters, ctx, ("parameters",))
        self.parameter_sets: dict[str, dict[str, Any]] = {}
        for sname, table in doc.get("parameter_sets", {}).items():
            path = ("parameter_sets", sname)
            if not isinstance(table, dict):
                raise ctx.error(f"parameter set {sname!r} must be a table", path)
            for k in table:
                if k not in self.parameters:
                    hint = WIRES_HINT if k == "wires" else ""
                    raise ctx.error(f"parameter set {sname!r} sets {k!r}, which [parameters] "
                                    "does not define" + suggest(k, self.parameters) + hint,
                                    path, k)
            self.parameter_sets[sname] = dict(table)

        self.subsystems = doc.get("subsystems", {})
        for sname, table in self.subsystems.items():
            path = ("subsystems", sname)
            if not IDENT.fullmatch(sname):
                raise ctx.error(f"subsystem name {sname!r} is not an identifier", path)
            if not isinstance(table, dict):
                raise ctx.error(f"subsystem {sname!r} must be a table", path)
            for k in table:
                if k not in DEF_KEYS:
                    raise ctx.error(f"unknown key {k!r} in subsystem definition"
                                    + suggest(k, DEF_KEYS), path, k)
            check_param_table(table.get("parameters", {}), ctx, (*path, "parameters"))

        self._solver_table = dict(doc.get("solver", {}))
        check_solver(self._solver_table if not has_refs(self._solver_table) else {}, ctx,
                      ("solver",))

        logt = doc.get("log", {})
        for k in logt:
            if k != "signals":
                hint = WIRES_HINT if k == "wires" else ""
                raise ctx.error(f"unknown key {k!r}" + suggest(k, ["signals"]) + hint,
                                ("log",), k)
        sig = logt.get("signals", [])
        if not isinstance(sig, list) or not all(isinstance(s, str) for s in sig):
            raise ctx.error("signals must be a list of strings such as \"plant.y\"",
                            ("log",), "signals")
        self.log: list[str] = list(sig)

        self.layout: dict[str, Any] = dict(doc.get("layout", {}))
        check_layout(self.layout, doc, ctx, ("layout",))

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
            check_wire_list(doc["wires"], ctx, ())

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
        return resolve_parameters(raw, self.context, ("parameters",))

    def solver_settings(self, param_set: str | None = None,
                        overrides: Mapping[str, Any] | None = None) -> RunSettings:
        """The ``[solver]`` table with references resolved and :meth:`with_solver` changes."""
        table = dict(self._solver_table)
        if has_refs(table):
            scope = Scope(self.parameter_values(param_set, overrides), self.context)
            table = {k: scope.resolve(v, ("solver",), k) for k, v in table.items()}
        settings = check_solver(table, self.context, ("solver",))
        if self._solver_changes:
            changed = {**table, **self._solver_changes}
            ctx = FileContext(f"{self.source} (command-line solver settings)", SourceLines(""),
                       self.base_dir)
            settings = check_solver(changed, ctx, ())
        return settings

    # -- building ---------------------------------------------------------------------------
    def diagram(self, param_set: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> Diagram:
        """Build the :class:`Diagram` (all blocks, subsystems, wires), or raise."""
        settings = self.solver_settings(param_set, overrides)
        values = self.parameter_values(param_set, overrides)
        d = Builder().file_diagram(self, values, dict(overrides or {}), [])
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
            raise self.context.wrap(e) from None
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
                line = self.context.lines.string(s)
                msg = str(e).split(": ", 1)[-1]
                raise self.context.error(f"signal {i + 1} {s!r}: {msg}", ("log",), "signals",
                                      None if line is None else line + 1) from None

    def runner_entry(self) -> RunnerEntry:
        """The registered runner named by ``[run] runner``."""
        if self.runner is None:
            raise DiagramFileError(f"{self.source}: the file has no [run] runner",
                                   file=self.source)
        try:
            entry = registry.get_runner(self.runner)
        except DiagramError as e:
            raise self.context.wrap(e, ("run",), "runner") from None
        self._checked_options(entry)
        return entry

    def runner_options(self) -> dict[str, Any]:
        """The ``[run]`` options (``runner`` aside) checked against the runner's declared
        schema, with its defaults filled in (unchecked when it declares none)."""
        return self._checked_options(self.runner_entry())

    def _checked_options(self, entry: RunnerEntry) -> dict[str, Any]:
        try:
            return entry.check_options(self.run_options)
        except ParameterError as e:
            raise self.context.error(e.detail, ("run",), e.param) from None

    def simulate(self, param_set: str | None = None,
                 overrides: Mapping[str, Any] | None = None, *, t_end: float | None = None,
                 progress: Any = None, **kwargs: Any):
        """Build and run with the file's solver settings (``kwargs`` go to ``simulate``)."""
        from blocksim.run.simulate import simulate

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


def load_file(path: str | os.PathLike, *, allow_paths: Sequence[str | os.PathLike] = ()
              ) -> DiagramFile:
    """Read and check a diagram file (nothing is built yet); see :class:`DiagramFile`.

    Subsystem files must lie in the file's folder (resolved) or one of ``allow_paths``.
    """
    return DiagramFile.read(path, allow_paths=allow_paths)


def load_diagram(path: str | os.PathLike, *, param_set: str | None = None,
                 overrides: Mapping[str, Any] | None = None,
                 allow_paths: Sequence[str | os.PathLike] = ()) -> Diagram:
    """Read ``path`` and build its :class:`Diagram`.

    Args:
        param_set: name of a ``[parameter_sets.<name>]`` table to apply over ``[parameters]``.
        overrides: ``{"Kp": 2.0}`` sets a ``[parameters]`` value; a dotted name sets a block
            parameter (``"kp.k"``) or a subsystem's parameter (``"ctrl.Kp"``, ``"ctrl.kp.k"``).
        allow_paths: folders outside the file's own from which subsystem files may be read
            (by default every file must lie in the diagram's folder, symbolic links resolved).

    The solver settings, logging list, layout and parameters are in ``diagram.meta``.
    Raises :class:`~blocksim.files.errors.DiagramFileError` for any mistake in the file(s).
    """
    return DiagramFile.read(path, allow_paths=allow_paths).diagram(param_set, overrides)


def loads_diagram(text: str, *, param_set: str | None = None,
                  overrides: Mapping[str, Any] | None = None, source: str = "<string>",
                  base_dir: str | os.PathLike = ".",
                  allow_paths: Sequence[str | os.PathLike] = ()) -> Diagram:
    """Like :func:`load_diagram`, from the text of a file (its folder: ``base_dir``)."""
    return DiagramFile.parse(text, source=source, base_dir=base_dir,
                             allow_paths=allow_paths).diagram(param_set, overrides)


__all__ = ["DiagramFile", "RunSettings", "load_diagram", "load_file", "loads_diagram",
           "parse_assignment", "parse_value"]
