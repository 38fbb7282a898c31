"""Campaign files (TOML): the diagram, what to vary, what to measure, what must hold.

The format is documented in ``docs/campaign-format.md``. Reading happens in two steps:

* :meth:`Campaign.read` parses the file and checks its structure (tables, keys, kinds of
  values) without touching the diagram;
* :meth:`Campaign.plan` loads the diagram, builds the model once, resolves every varied name
  against it (block parameters, initial states, ``[parameters]`` values), checks metrics,
  traces and criteria, and generates every case.

Every mistake is a :class:`~blocksim.files.DiagramFileError` whose message starts with the
campaign file and the table (and line), like the diagram loader's: the ``blocksim sweep``
command turns it into exit code 2.

The tables and keys, and the checks of each set, are in :mod:`blocksim.campaign.schema`;
resolving the varied names and generating the cases (deterministically, independent of
chunking) in :mod:`blocksim.campaign.cases`.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.campaign.cases import (
    Entry,
    SetInfo,
    Target,
    element_labels,
    element_name,
    entry_values,
    make_case,
    resolve_targets,
    set_size,
    stable_key,
)
from blocksim.campaign.execute import Case, ChunkSpec, Criterion, TraceSpec
from blocksim.campaign.measures import (
    ReportSettings,
    resolve_criteria,
    resolve_metrics,
    resolve_report,
    resolve_traces,
)
from blocksim.campaign.schema import (
    CAMPAIGN_KEYS,
    CRITERION_KEYS,
    DEFAULT_CHUNK_SIZE,
    FORMAT_VERSION,
    MAX_CASES,
    OPS,
    REPORT_KEYS,
    SOLVER_KEYS,
    TOP_KEYS,
    TRACE_KEYS,
    SetTable,
    check_horizon,
    check_named,
    check_set,
    describe,
    is_finite_number,
    is_number,
)
from blocksim.errors import DiagramError, suggest
from blocksim.files.document import FileContext, SourceLines, parse_toml_text, read_toml_text
from blocksim.files.errors import DiagramFileError
from blocksim.files.subsystems import allowed_folders, is_inside, real_path
from blocksim.run.outputs import MAX_NAME, OutputFolderError, safe_path_component


@dataclass
class Plan:
    """A campaign resolved against its model: every case, and what each run computes."""

    campaign: Campaign
    spec: ChunkSpec
    cases: list[Case]
    columns: list[str]
    labels: list[str]
    nominal: np.ndarray
    sets: list[SetInfo]
    report: ReportSettings
    chunk_size: int
    cases_hash: str

    @property
    def metric_names(self) -> list[str]:
        return self.spec.metric_names

    @property
    def criteria(self) -> tuple[Criterion, ...]:
        return self.spec.criteria

    @property
    def traces(self) -> tuple[TraceSpec, ...]:
        return self.spec.traces

    @property
    def n_chunks(self) -> int:
        return -(-len(self.cases) // self.chunk_size)

    def chunk_range(self, k: int, limit: int | None = None) -> tuple[int, int]:
        """``(first, count)`` of chunk ``k`` (cut at ``limit`` cases when given)."""
        first = k * self.chunk_size
        end = min(first + self.chunk_size, len(self.cases))
        if limit is not None:
            end = min(end, limit)
        return first, max(0, end - first)

    def chunks(self, limit: int | None = None) -> list[tuple[int, int, int]]:
        """``(k, first, count)`` of every chunk holding cases below ``limit``."""
        n = len(self.cases) if limit is None else min(limit, len(self.cases))
        return [(k, *self.chunk_range(k, n)) for k in range(-(-n // self.chunk_size))]


class Campaign:
    """A parsed and structurally checked campaign file (see the module docstring)."""

    def __init__(self, doc: dict[str, Any], text: str, source: str, path: Path,
                 allow_paths: tuple[str, ...] = ()):
        self.doc = doc
        #: Folders outside this file's own from which the diagram and its subsystem files
        #: may be read (``--allow-path``).
        self.allow_paths = tuple(allow_paths)
        self.text = text
        self.source = source
        self.path = path
        self.base_dir = path.parent
        #: Locates messages about this file (table and line).
        self.context = FileContext(source, SourceLines(text), self.base_dir)
        self._check()

    # -- reading ------------------------------------------------------------------------------
    @classmethod
    def read(cls, path: str | os.PathLike, *, source: str | None = None,
             allow_paths: Sequence[str | os.PathLike] = ()) -> Campaign:
        """Read and check ``path`` (the diagram is not loaded yet). The diagram and its
        subsystem files must lie in this file's folder or ``allow_paths``."""
        p = Path(path)
        source = source or os.fspath(path)
        text = read_toml_text(p, source, "campaign")
        return cls.parse(text, source=source, path=p, allow_paths=allow_paths)

    @classmethod
    def parse(cls, text: str, *, source: str = "<string>",
              path: str | os.PathLike = "campaign.toml",
              allow_paths: Sequence[str | os.PathLike] = ()) -> Campaign:
        """Parse campaign-file ``text``; ``path`` locates the diagram file it names."""
        doc = parse_toml_text(text, source)
        return cls(doc, text, source, Path(path), tuple(map(os.fspath, allow_paths)))

    def error(self, msg: str, path: tuple[str, ...] = (), key: str | None = None
              ) -> DiagramFileError:
        """A :class:`DiagramFileError` located in this file (table and line)."""
        return self.context.error(msg, path, key)

    def _table(self, name: str) -> dict[str, Any]:
        v = self.doc.get(name, {})
        if not isinstance(v, dict):
            raise self.error(f"'{name}' must be a table ([{name}]), got {describe(v)}", (),
                             name)
        return v

    def _check(self) -> None:
        doc = self.doc
        for k in doc:
            if k not in TOP_KEYS:
                raise self.error(f"unknown top-level table or key {k!r}"
                                 + suggest(k, TOP_KEYS, list_known=False)
                                 + f"; a campaign file has: {', '.join(TOP_KEYS)}", (), k)
        camp = self._table("campaign")
        if "campaign" not in doc:
            raise self.error("no [campaign] table: it names the diagram file "
                             "(diagram = \"model.toml\")")
        path = ("campaign",)
        for k in camp:
            if k not in CAMPAIGN_KEYS:
                raise self.error(f"unknown key {k!r}" + suggest(k, CAMPAIGN_KEYS)
                                 + f"; [campaign] has: {', '.join(CAMPAIGN_KEYS)}", path, k)
        fmt = camp.get("format", FORMAT_VERSION)
        if not isinstance(fmt, int) or isinstance(fmt, bool) or fmt < 1:
            raise self.error("format must be a positive integer", path, "format")
        if fmt > FORMAT_VERSION:
            raise self.error(f"format {fmt} is newer than this blocksim reads "
                             f"({FORMAT_VERSION})", path, "format")
        diagram = camp.get("diagram")
        if not isinstance(diagram, str) or not diagram.strip():
            raise self.error("diagram must be the diagram file's path, relative to this file "
                             "(diagram = \"model.toml\")", path, "diagram")
        self.diagram = diagram
        default = re.sub(r"[^A-Za-z0-9_-]", "_", self.path.stem)[:MAX_NAME] or "campaign"
        self.name = camp.get("name", default)
        # The name is the default output folder (out/<name>): one safe path component,
        # refused rather than mapped (blocksim.run.outputs.safe_path_component).
        try:
            ok = safe_path_component(self.name, "name") == self.name
        except OutputFolderError:
            ok = False
        if not ok:
            raise self.error("name must be a non-empty string of letters, digits, _ . - "
                             f"(ASCII), not starting with '.', at most {MAX_NAME} characters: "
                             "it names the output folder", path, "name")
        self.description = camp.get("description", "")
        if not isinstance(self.description, str):
            raise self.error("description must be a string", path, "description")
        self.param_set = camp.get("param_set")
        if self.param_set is not None and not isinstance(self.param_set, str):
            raise self.error("param_set must be the name of a [parameter_sets.<name>] table",
                             path, "param_set")
        ov = camp.get("overrides", {})
        if not isinstance(ov, dict):
            raise self.error("overrides must be a table of NAME = VALUE (as --set)", path,
                             "overrides")
        self.overrides: dict[str, Any] = dict(ov)
        self.seed = camp.get("seed")
        if self.seed is not None and (not isinstance(self.seed, int) or isinstance(
                self.seed, bool) or self.seed < 0):
            raise self.error(f"seed must be a non-negative integer, got {describe(self.seed)}",
                             path, "seed")
        cs = camp.get("chunk_size", DEFAULT_CHUNK_SIZE)
        if not isinstance(cs, int) or isinstance(cs, bool) or cs < 1:
            raise self.error(f"chunk_size must be a positive integer, got {describe(cs)}",
                             path, "chunk_size")
        self.chunk_size = cs
        t_end = camp.get("t_end")
        if t_end is not None and not is_finite_number(t_end):
            raise self.error(f"t_end must be a finite number (s), got {describe(t_end)}", path,
                             "t_end")
        self.t_end = None if t_end is None else float(t_end)

        solver = self._table("solver")
        for k in solver:
            if k not in SOLVER_KEYS:
                hint = ("; the horizon is [campaign] t_end" if k == "t_end" else "")
                raise self.error(f"unknown solver setting {k!r}" + suggest(k, SOLVER_KEYS)
                                 + hint, ("solver",), k)
        self.solver = dict(solver)

        labels = self._table("labels")
        for k, v in labels.items():
            if not isinstance(v, (str, list)) or (isinstance(v, list) and not all(
                    isinstance(s, str) for s in v)):
                raise self.error(f"labels of {k!r} must be a string or a list of strings",
                                 ("labels",), k)
        self.labels = dict(labels)

        sets = self._table("sets")
        if not sets:
            raise self.error("no [sets.<name>] table: a campaign needs at least one set of "
                             "cases")
        self.sets = [check_set(self.context, n, t, self.seed) for n, t in sets.items()]

        self.metrics_table = check_named(self.context, self._table("metrics"), "metrics",
                                         ("fn",))
        if not self.metrics_table:
            raise self.error("no [metrics]: name at least one metric, e.g. "
                             "e_max = { fn = \"max_abs\", signal = \"err.y\" }")
        self.traces_table = check_named(self.context, self._table("traces"), "traces",
                                        ("signal",))
        for n, t in self.traces_table.items():
            for k in t:
                if k not in TRACE_KEYS:
                    raise self.error(f"trace {n!r}: unknown key {k!r}" + suggest(k, TRACE_KEYS),
                                     ("traces",), n)
        crit = self._table("criteria")
        for n, t in crit.items():
            if not isinstance(t, dict):
                raise self.error(f"criterion {n!r} must be a table {{ metric = ..., op = "
                                 f"\"<\", value = ... }}", ("criteria",), n)
            for k in t:
                if k not in CRITERION_KEYS:
                    raise self.error(f"criterion {n!r}: unknown key {k!r}"
                                     + suggest(k, CRITERION_KEYS), ("criteria",), n)
            for k in CRITERION_KEYS:
                if k not in t:
                    raise self.error(f"criterion {n!r} needs {k!r}", ("criteria",), n)
            if t["op"] not in OPS:
                raise self.error(f"criterion {n!r}: op must be one of {' '.join(OPS)}, got "
                                 f"{describe(t['op'])}", ("criteria",), n)
            if not is_number(t["value"]):
                raise self.error(f"criterion {n!r}: value must be a number", ("criteria",), n)
        self.criteria_table = dict(crit)
        rep = self._table("report")
        for k in rep:
            if k not in REPORT_KEYS:
                raise self.error(f"unknown key {k!r}" + suggest(k, REPORT_KEYS), ("report",), k)
        self.report_table = dict(rep)


    # -- identity ------------------------------------------------------------------------------
    def diagram_path(self) -> Path:
        """The diagram file, relative to this file's folder."""
        return self.base_dir / self.diagram

    def diagram_source(self) -> str:
        """The diagram file's name for messages (relative like this file's)."""
        return os.path.normpath(os.path.join(os.path.dirname(self.source), self.diagram))

    def campaign_hash(self, diagram_text: str) -> str:
        """Identity of the results: the file's content (as data, so comments and layout do
        not count) without ``[report]`` and the chunk size, and the diagram file's text."""
        doc = {k: v for k, v in self.doc.items() if k != "report"}
        doc["campaign"] = {k: v for k, v in doc.get("campaign", {}).items()
                           if k not in ("chunk_size", "description")}
        payload = json.dumps({"campaign": doc, "diagram": hashlib.sha256(
            diagram_text.encode("utf-8")).hexdigest()}, sort_keys=True, default=str)
        return hashlib.sha256(payload.encode("utf-8")).hexdigest()

    # -- resolving and generating ----------------------------------------------------------------
    def plan(self, chunk_size: int | None = None) -> Plan:
        """Load the diagram, build the model, resolve every name and generate every case."""
        from blocksim.files.loader import DiagramFile

        dpath = self.diagram_path()
        dsource = self.diagram_source()
        if "\0" in self.diagram:
            raise self.error("diagram: the path contains a NUL byte", ("campaign",), "diagram")
        real = real_path(dpath)
        if not any(is_inside(real, d) for d in (real_path(self.base_dir),
                                                *allowed_folders(self.allow_paths))):
            raise self.error(f"diagram file {self.diagram!r} is outside this file's folder "
                             f"(it resolves to {real}); pass --allow-path DIR to allow it",
                             ("campaign",), "diagram")
        try:
            found = dpath.is_file()
        except OSError as e:  # a name too long for the file system, say
            raise self.error(f"diagram file cannot be read: {e.strerror}", ("campaign",),
                             "diagram") from None
        if not found:
            near = ""
            if dpath.parent.is_dir():
                near = suggest(dpath.name, [q.name for q in dpath.parent.glob("*.toml")])
            raise self.error(f"diagram file {self.diagram!r} not found (looked for "
                             f"{dsource}){near}", ("campaign",), "diagram")
        dfile = DiagramFile.read(dpath, source=dsource, allow_paths=self.allow_paths,
                                 within=self.base_dir)
        if self.solver:
            try:
                dfile = dfile.with_solver(**self.solver)
            except DiagramError as e:
                raise self.error(str(e).split(": ", 1)[-1], ("solver",)) from None
        try:
            model = dfile.build(self.param_set, self.overrides)
            settings = dfile.solver_settings(self.param_set, self.overrides)
        except DiagramFileError as e:
            raise DiagramFileError(f"{e} (diagram of campaign {self.source})", file=e.file,
                                   line=e.line) from None
        t_end = self.t_end if self.t_end is not None else settings.t_end
        if t_end is None:
            raise self.error("no horizon: set [campaign] t_end (the diagram's [solver] has no "
                             "t_end)", ("campaign",))
        if not t_end > settings.t_start:
            raise self.error(f"t_end ({t_end:g}) must be after the diagram's t_start "
                             f"({settings.t_start:g})", ("campaign",), "t_end")
        check_horizon(self.context, settings, t_end, self.solver)
        file_values = dfile.parameter_values(self.param_set, self.overrides)

        # Resolve the sets' entries.
        resolved: list[tuple[SetTable, list[Entry]]] = []
        targets: dict[str, Target] = {}
        nominal: dict[str, np.ndarray] = {}
        for st in self.sets:
            entries: list[Entry] = []
            seen: dict[tuple[str, int], str] = {}
            for raw in st.entries:
                for tgt in resolve_targets(self.context, raw, model, file_values, nominal):
                    for e in tgt.flat.tolist():
                        other = seen.get((tgt.key, e))
                        if other is not None:
                            raise self.error(f"{raw.target!r} and {other!r} both set element "
                                             f"{e} of {tgt.key}", raw.path, raw.target)
                        seen[(tgt.key, e)] = raw.target
                    entry = Entry(raw, tgt)
                    entry.values = entry_values(self.context, raw, tgt)
                    entries.append(entry)
                    targets.setdefault(tgt.key, tgt)
            resolved.append((st, entries))

        # Columns: every element of every varied quantity, in order of first appearance.
        columns: list[str] = []
        col_of: dict[tuple[str, int], int] = {}
        labels: list[str] = []
        nominal_row: list[float] = []
        for key, tgt in targets.items():
            used = sorted({e for _, ents in resolved for en in ents if en.target.key == key
                           for e in en.target.flat.tolist()})
            lab = element_labels(self.context, self.labels, key, tgt)
            for e in used:
                col_of[(key, e)] = len(columns)
                columns.append(element_name(key, tgt.shape, e))
                labels.append(lab[e] if lab else columns[-1])
                nominal_row.append(float(nominal[key].reshape(-1)[e]))
        nominal_arr = np.array(nominal_row, dtype=float)

        cases: list[Case] = []
        sets: list[SetInfo] = []
        for st, entries in resolved:
            first = len(cases)
            n = set_size(st, entries)
            if first + n > MAX_CASES:
                raise self.error(f"set {st.name!r} makes the campaign {first + n} cases, more "
                                 f"than {MAX_CASES}", ("sets", st.name))
            for j in range(n):
                cases.append(make_case(self.seed, first + j, j, st, entries, targets, nominal,
                                       col_of, nominal_arr))
            sets.append(SetInfo(st.name, st.description, first, n, st.design))

        ctx = self.context
        metrics = resolve_metrics(ctx, self.metrics_table, model)
        names = [n for m in metrics for n in m.names]
        traces = resolve_traces(ctx, self.traces_table, model, settings.t_start, t_end)
        criteria = resolve_criteria(ctx, self.criteria_table, names)
        report = resolve_report(ctx, self.report_table, names, criteria)
        spec = ChunkSpec(dfile.text, dsource, os.fspath(dpath), self.param_set,
                         dict(self.overrides), float(t_end), settings.simulate_kwargs(),
                         tuple(metrics), tuple(traces), tuple(criteria),
                         root=os.fspath(dfile.root), allow_paths=self.allow_paths)
        cs = chunk_size if chunk_size is not None else self.chunk_size
        if cs < 1:
            raise DiagramError(f"chunk size must be positive, got {cs}")
        h = hashlib.sha256(json.dumps(columns).encode())
        for c in cases:
            h.update(c.set.encode())
            h.update(np.ascontiguousarray(c.row, dtype="<f8").tobytes())
        return Plan(self, spec, cases, columns, labels, nominal_arr, sets, report, cs,
                    h.hexdigest())

def load_campaign(path: str | os.PathLike) -> Campaign:
    """Read and check a campaign file (the diagram is loaded by :meth:`Campaign.plan`)."""
    return Campaign.read(path)


__all__ = ["Campaign", "DEFAULT_CHUNK_SIZE", "Entry", "FORMAT_VERSION", "Plan",
           "ReportSettings", "SetInfo", "Target", "load_campaign", "stable_key"]
