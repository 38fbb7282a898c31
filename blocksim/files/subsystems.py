"""Subsystems in diagram files: other files (``file = "..."``) and inline definitions.

A block ``type = "subsystem"`` names exactly one of a subsystem file, read once per build and
cached, or a ``[subsystems.<name>]`` definition of the same file; either is given parameters,
a parameter set (files only) and dotted overrides passed further down. Cycles of files or of
definitions are refused with the chain that closes them.
"""

from __future__ import annotations

import copy
import errno
import os
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from blocksim.errors import DiagramError, suggest
from blocksim.files.document import parse_toml_text, read_toml_text
from blocksim.files.errors import DiagramFileError
from blocksim.files.limits import MAX_SUBSYSTEM_DEPTH, MAX_SUBSYSTEM_FILES, ExpansionBudget
from blocksim.files.references import Scope, resolve_parameters
from blocksim.files.schema import SUBSYSTEM_KEYS, TOP_KEYS, WIRES_HINT
from blocksim.model.diagram import Diagram

#: How many "(subsystem ... from ...)" notes a message collects on its way up.
_NOTES = 3
#: A :class:`~blocksim.files.loader.DiagramFile` (not imported: the loader imports this module).
AnyDiagramFile = Any


def real_path(p: Path) -> Path:
    """``p`` resolved (symbolic links followed, a loop of them left as it is)."""
    try:
        return Path(os.path.realpath(p))
    except (OSError, ValueError):
        return p.absolute()


def is_inside(p: Path, folder: Path) -> bool:
    """Whether the resolved path ``p`` is ``folder`` or inside it."""
    return p == folder or folder in p.parents


def allowed_folders(paths: Sequence[str | os.PathLike]) -> tuple[Path, ...]:
    """``--allow-path`` folders, resolved; each must exist (a :class:`DiagramError` if not)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out = []
    for p in paths:
        if "\0" in os.fspath(p):
            raise DiagramError(f"allowed path {os.fspath(p)!r} contains a NUL byte")
        real = real_path(Path(p))
        if not real.exists():
            raise DiagramError(f"--allow-path {os.fspath(p)}: no such file or folder")
        out.append(real)
    return tuple(out)


def read_subsystem_file(cls: Any, target: Path, src: str, parent: AnyDiagramFile
                        ) -> AnyDiagramFile:
    """Read and check the subsystem file ``target`` for ``parent``, whose folder rules it
    inherits. Until it is known to be a diagram file, no message quotes anything from it
    (it may be any file of the tree, or of an ``--allow-path`` folder)."""
    text = read_toml_text(target, src, "subsystem", quiet=True)
    doc = parse_toml_text(text, src, quiet=True)
    foreign = [k for k in doc if k not in TOP_KEYS]
    if foreign or not isinstance(doc.get("blocks"), dict):
        why = (f"it has {len(foreign)} top-level table(s) or key(s) a diagram file does not "
               "have" if foreign else "it has no [blocks] table")
        raise DiagramFileError(f"{src}: not a diagram file: {why}", file=src)
    return cls(doc, text, src, target.parent, target, root=parent.root,
               allow_paths=parent.allow_paths)


class SubsystemBuilder:
    """The subsystem half of :class:`~blocksim.files.builder.Builder`.

    Relies on the builder's ``cache`` (parsed files by real path), ``budget`` (of ``${}``
    substitution), ``depth`` (subsystems open above), ``file_diagram`` and ``definition``.
    """

    cache: dict[Path, Any]
    budget: ExpansionBudget
    depth: int

    def file_diagram(self, f: AnyDiagramFile, values: dict[str, Any], overrides: dict[str, Any],
                     stack: list[tuple[Path, str]]) -> Diagram:
        """The diagram of a whole file (implemented by the builder)."""
        raise NotImplementedError

    def definition(self, f: AnyDiagramFile, path: tuple[str, ...], table: Mapping[str, Any],
                   values: dict[str, Any], overrides: dict[str, Any], name: str,
                   files: list[tuple[Path, str]], uses: list[str]) -> Diagram:
        """One diagram definition (implemented by the builder)."""
        raise NotImplementedError

    def subsystem(self, f: AnyDiagramFile, bpath: tuple[str, ...], bname: str, btable: dict,
                  scope: Scope, overrides: dict[str, Any], files: list[tuple[Path, str]],
                  uses: list[str]) -> Diagram:
        """A ``type = "subsystem"`` block: a subsystem file (``file``) or definition (``use``).

        ``files`` are the files open above (for cycles), ``uses`` the definitions.
        """
        ctx = f.context
        if self.depth >= MAX_SUBSYSTEM_DEPTH:
            raise ctx.error(f"subsystems nested deeper than the limit of {MAX_SUBSYSTEM_DEPTH} "
                            "levels", bpath)
        # sample_time / method: the subsystem runs at a sample time (docs/hybrid.md)
        rate = {k: scope.resolve(btable[k], bpath, k) for k in ("sample_time", "method")
                if k in btable}
        table = {k: v for k, v in btable.items() if k not in rate}
        self.depth += 1
        try:
            sub = self._subsystem(f, bpath, bname, table, scope, overrides, files, uses)
        finally:
            self.depth -= 1
        if "method" in rate and "sample_time" not in rate:
            raise ctx.error("method needs a sample_time (the subsystem's period)", bpath,
                            "method")
        if rate:
            try:
                sub = copy.copy(sub).run_at(rate["sample_time"], rate.get("method", "rk4"))
            except DiagramError as e:
                raise ctx.error(str(e), bpath, "sample_time") from None
        return sub

    def _subsystem(self, f: AnyDiagramFile, bpath: tuple[str, ...], bname: str, btable: dict,
                   scope: Scope, overrides: dict[str, Any], files: list[tuple[Path, str]],
                   uses: list[str]) -> Diagram:
        ctx = f.context
        for k in btable:
            if k not in SUBSYSTEM_KEYS:
                hint = WIRES_HINT if k == "wires" else ""
                raise ctx.error(f"unknown key {k!r} for a subsystem" + suggest(k, SUBSYSTEM_KEYS)
                                + f"; a subsystem block has: {', '.join(SUBSYSTEM_KEYS)}"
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
        if "\0" in ref:
            raise ctx.error("file: the path contains a NUL byte", bpath, "file")
        target = f.base_dir / ref
        src = os.path.normpath(os.path.join(os.path.dirname(f.source), ref)) if (
            f.source != "<string>") else os.fspath(target)
        real = real_path(target)
        if not any(is_inside(real, d) for d in (f.root, *f.allow_paths)):
            raise ctx.error(f"subsystem file {ref!r} is outside the diagram's folder "
                            f"{f.root} (it resolves to {real}); files may not leave the top "
                            "diagram's folder unless the command is given --allow-path DIR "
                            "(allow_paths= in Python)", bpath, "file")
        chain_paths = [p for p, _ in files]
        if real in chain_paths:
            names = [s for _, s in files] + [src]
            raise ctx.error("cycle of subsystem files: " + " -> ".join(names), bpath, "file")
        try:
            regular = stat.S_ISREG(os.stat(target).st_mode)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise ctx.error(f"subsystem file {ref!r} cannot be read: a loop of symbolic "
                                "links", bpath, "file") from None
            regular = None
        if regular is False:
            raise ctx.error(f"subsystem file {ref!r} is not a regular file", bpath, "file")
        if regular is None:
            near = ""
            if target.parent.is_dir():
                near = suggest(target.name, [q.name for q in target.parent.glob("*.toml")])
            raise ctx.error(f"subsystem file {ref!r} not found (looked for {src}){near}",
                            bpath, "file")
        note = f" (subsystem {bname!r} from {f.source}, line {ctx.line(bpath) or '?'})"
        try:
            sub = self.cache.get(real)
            if sub is None:
                if len(self.cache) >= MAX_SUBSYSTEM_FILES:
                    raise ctx.error(f"more than the limit of {MAX_SUBSYSTEM_FILES} subsystem "
                                    "files", bpath, "file")
                sub = read_subsystem_file(type(f), target, src, f)
                self.cache[real] = sub
            unknown = [k for k in given if k not in sub.parameters]
            if unknown:
                k = unknown[0]
                raise ctx.error(f"subsystem file {src} has no parameter {k!r}"
                                + suggest(k, sub.parameters, list_known=False)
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
            # Say how the file was reached: a few levels up, and the top file.
            notes = str(e).count(" (subsystem ")
            if e.file != f.source and note not in str(e) and (notes < _NOTES
                                                               or len(files) <= 1):
                gap = " ..." if notes >= _NOTES else ""
                raise DiagramFileError(f"{e}{gap}{note}", file=e.file, line=e.line) from None
            raise
        d.meta.update(file=src, file_ref=ref, parameters=given, parameter_set=pset,
                      description=sub.description)
        return d

    def inline(self, f: AnyDiagramFile, bpath: tuple[str, ...], bname: str, use: Any,
               given: dict[str, Any], pset: Any, down: dict[str, Any],
               files: list[tuple[Path, str]], uses: list[str]) -> Diagram:
        """A subsystem built from this file's ``[subsystems.<use>]`` definition."""
        ctx = f.context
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
        values = resolve_parameters(raw, ctx, (*dpath, "parameters"), self.budget)
        d = self.definition(f, dpath, table, values, down, use, files, [*uses, use])
        d.meta.update(subsystem=use, parameters=given, description=table.get("description", ""))
        return d
