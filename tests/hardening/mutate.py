"""A generator of bad input for the diagram and campaign files, written apart from the fixes.

Every case is derived from one shipped file under ``diagrams/`` and from a seed alone:
:func:`make_case` with the same ``(seed, index)`` gives the same bytes on every machine
(``random.Random`` seeded with a string; no hash randomisation, no clock). A case is
materialised into a sandbox (:meth:`Case.materialize`)::

    ROOT/tree/      a copy of diagrams/ with the mutated file (and any extra files) in it
    ROOT/outside/   a file the diagram must never read (its text holds a sentinel)
    ROOT/cwd/       the working directory of the commands (must stay empty but for out/)

Two families of mutation: *structure* mutations parse the file, change the data and write it
back as TOML (:mod:`tests.hardening.tomlw`); *raw* mutations change the bytes. The table
:data:`MUTATIONS` names them all; ``python -m tests.hardening.mutate --list`` prints it and
``python -m tests.hardening.mutate SEED INDEX`` prints one case.
"""

from __future__ import annotations

import random
import sys
import threading
from collections.abc import Callable

from tests.hardening import rawtext, structure
from tests.hardening.cases import (
    OUTSIDE_MARK,
    REPO,
    ROOT_MARK,
    SENTINEL,
    SHIPPED,
    Case,
    Mutated,
    Source,
    shipped_files,
)

__all__ = ["MUTATIONS", "OUTSIDE_MARK", "REPO", "ROOT_MARK", "SENTINEL", "SHIPPED", "Case",
           "Mutated", "Source", "generate", "make_case", "shipped_files"]

MUTATIONS: dict[str, tuple[Callable[[random.Random, Source], Mutated], tuple[str, ...]]] = {
    "drop_key": (structure.drop_key, ("diagram", "campaign")),
    "retype": (structure.retype, ("diagram", "campaign")),
    "extreme_number": (structure.extreme_number, ("diagram", "campaign")),
    "long_string": (structure.long_string, ("diagram", "campaign")),
    "unicode_text": (structure.unicode_text, ("diagram", "campaign")),
    "deep_nesting": (structure.deep_nesting, ("diagram", "campaign")),
    "ref_chain": (structure.ref_chain, ("diagram",)),
    "path_trick": (structure.path_trick, ("diagram", "campaign")),
    "symlink_out": (structure.symlink_out, ("diagram", "campaign")),
    "subsystem_chain": (structure.subsystem_chain, ("diagram",)),
    "miswire": (structure.miswire, ("diagram",)),
    "expression": (structure.expression, ("diagram",)),
    "solver": (structure.solver, ("diagram", "campaign")),
    "run_table": (structure.run_table, ("diagram",)),
    "names": (structure.names, ("diagram", "campaign")),
    "campaign_values": (structure.campaign_values, ("campaign",)),
    "empty": (structure.empty, ("diagram", "campaign")),
    "byte_flip": (rawtext.byte_flip, ("diagram", "campaign")),
    "truncate": (rawtext.truncate, ("diagram", "campaign")),
    "insert_chars": (rawtext.insert_chars, ("diagram", "campaign")),
    "encoding": (rawtext.encoding, ("diagram", "campaign")),
    "line_ops": (rawtext.line_ops, ("diagram", "campaign")),
}


def make_case(seed: int, index: int, *, mutation: str | None = None,
              target: str | None = None, kind: str | None = None) -> Case:
    """The case ``index`` of ``seed``: a file and a mutation drawn from the seed alone.

    ``mutation``, ``target`` and ``kind`` ("diagram" or "campaign") pin the class, the file or
    the kind of file; the rest is still drawn from the seed. The files drawn from are the
    shipped ones, sorted by path: adding a file to diagrams/ changes which file a case uses
    (``Case.describe`` names it).
    """
    rng = random.Random(f"blocksim-hardening:{seed}:{index}")
    sources = [s for s in _sources() if kind is None or s.kind == kind]
    src = rng.choice(sources)
    name = rng.choice(sorted(n for n, (_, kinds) in MUTATIONS.items()
                             if kind is None or kind in kinds))
    if target is not None:
        src = next(s for s in sources if s.rel == target)
    if mutation is not None:
        name = mutation
    fn, kinds = MUTATIONS[name]
    if src.kind not in kinds:
        src = rng.choice([s for s in sources if s.kind in kinds])
    m = fn(rng, src)
    return Case(seed, index, src.rel, src.kind, name, m.detail, m.text, tuple(m.extra_files),
                tuple(m.links), tuple(m.run_args), m.default_out, m.expect)


_SOURCES: list[Source] = []
# The stress mode draws cases from a thread pool: without the lock, two threads could both
# find the list empty and fill it twice, and a case would then not be the one its
# "regenerate" line names.
_SOURCES_LOCK = threading.Lock()


def _sources() -> list[Source]:
    with _SOURCES_LOCK:
        if not _SOURCES:
            _SOURCES.extend(shipped_files())
    return _SOURCES


def generate(seed: int, count: int) -> list[Case]:
    """``count`` cases of ``seed`` (indices 0 .. count-1)."""
    return [make_case(seed, i) for i in range(count)]


if __name__ == "__main__":  # pragma: no cover
    if sys.argv[1:2] == ["--list"]:
        for n, (f, kinds) in MUTATIONS.items():
            print(f"{n:<16} {'/'.join(kinds):<16} {(f.__doc__ or '').strip()}")
    else:
        c = make_case(int(sys.argv[1]), int(sys.argv[2]))
        print(c.describe())
        sys.stdout.write(c.text.decode("utf-8", "replace")[:4000] + "\n")
