"""The pieces of the mutation generator: a case, a mutation's result, the shipped files, and
helpers that walk and change a parsed document (see :mod:`tests.hardening.mutate`)."""

from __future__ import annotations

import os
import random
import re
import shutil
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.hardening.tomlw import dumps

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "diagrams"
#: Written into ROOT/outside/secret.toml; an error message that shows it leaked the file.
SENTINEL = "hardening_sentinel_7f3a"
#: Placeholders replaced when a case is materialised (paths depend on the sandbox).
ROOT_MARK, OUTSIDE_MARK = "@ROOT@", "@OUTSIDE@"


@dataclass(frozen=True)
class Case:
    """One mutated input: which file, what was done to it, and the bytes to write."""

    seed: int
    index: int
    target: str                      # path of the mutated file, relative to diagrams/
    kind: str                        # "diagram" or "campaign"
    mutation: str                    # a key of MUTATIONS
    detail: str                      # what was changed, in words
    text: bytes                      # the mutated file's new content
    extra_files: tuple[tuple[str, bytes], ...] = ()
    links: tuple[tuple[str, str], ...] = ()      # (relative path, link target)
    run_args: tuple[str, ...] = ()   # extra arguments for `blocksim run`
    default_out: bool = False        # run without --out (names must stay inside out/)
    expect: tuple[int, ...] = (0, 1, 2)          # the exit codes that are right for it

    @property
    def ident(self) -> str:
        """``SEED:INDEX`` — enough to regenerate the case."""
        return f"{self.seed}:{self.index}"

    def describe(self) -> str:
        """One line: the case's id, file, mutation and detail."""
        return f"case {self.ident} {self.target} [{self.mutation}] {self.detail}"

    def materialize(self, root: Path) -> Path:
        """Write the sandbox under ``root`` (see the module docstring); the target's path."""
        root = Path(root)
        tree = root / "tree"
        if tree.exists():
            shutil.rmtree(tree)
        shutil.copytree(SHIPPED, tree)
        if self.kind == "campaign":  # the diagrams it sweeps: their horizons cut too
            for p in tree.rglob("*.toml"):
                p.write_bytes(cut_horizon(p.read_bytes()))
        (root / "outside").mkdir(parents=True, exist_ok=True)
        (root / "outside" / "secret.toml").write_text(
            f'{SENTINEL} = "{SENTINEL}"\n[blocks.{SENTINEL}]\ntype = "Gain"\n', encoding="utf-8")
        (root / "cwd").mkdir(exist_ok=True)
        for rel, data in ((self.target, self.text), *self.extra_files):
            p = tree / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(self._subst(data, root))
        for rel, dest in self.links:
            p = tree / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.unlink(missing_ok=True)
            os.symlink(self._subst(dest.encode(), root).decode(), p)
        return tree / self.target

    @staticmethod
    def _subst(data: bytes, root: Path) -> bytes:
        outside = str(root / "outside" / "secret.toml")
        return data.replace(ROOT_MARK.encode(), str(root).encode()).replace(
            OUTSIDE_MARK.encode(), outside.encode())


@dataclass
class Mutated:
    """What a mutation function returns; :func:`make_case` adds the rest."""

    text: bytes
    detail: str
    extra_files: list[tuple[str, bytes]] = field(default_factory=list)
    links: list[tuple[str, str]] = field(default_factory=list)
    run_args: list[str] = field(default_factory=list)
    default_out: bool = False
    expect: tuple[int, ...] = (0, 1, 2)


@dataclass(frozen=True)
class Source:
    """A shipped file: its relative path, bytes, parsed document and kind."""

    rel: str
    raw: bytes
    doc: dict[str, Any]
    kind: str


def cut_horizon(raw: bytes) -> bytes:
    """``raw`` with a ``t_end`` over 20 s cut to 2 s. A valid campaign mutant is swept for real
    (two cases): its AHV horizons (170 and 300 s) are cut so that the cases stay well inside
    the timeout, and so are the diagrams' in the sandbox, which a campaign whose own
    ``t_end`` a mutation deleted falls back to."""
    return re.sub(rb"(?m)^t_end = (\d+(?:\.\d*)?)", lambda m: m.group(0) if float(
        m.group(1)) <= 20 else b"t_end = 2.0", raw, count=1)


def shipped_files() -> list[Source]:
    """Every ``.toml`` file under ``diagrams/``, sorted by path (campaign horizons cut)."""
    out = []
    for p in sorted(SHIPPED.rglob("*.toml")):
        raw = p.read_bytes()
        if b"[campaign]" in raw:
            raw = cut_horizon(raw)
        doc = tomllib.loads(raw.decode("utf-8"))
        out.append(Source(p.relative_to(SHIPPED).as_posix(), raw, doc,
                          "campaign" if "campaign" in doc else "diagram"))
    return out


# -- helpers on the parsed document ----------------------------------------------------------
def copy_doc(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: copy_doc(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [copy_doc(v) for v in doc]
    return doc


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and list indices) to a value of ``doc``, tables included."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(
        doc, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out += paths(v, (*prefix, k))
    return out


def get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def set_value(doc: Any, path: tuple, value: Any) -> None:
    get(doc, path[:-1])[path[-1]] = value


def leaves(doc: Any) -> list[tuple]:
    return [p for p in paths(doc) if not isinstance(get(doc, p), dict | list)]


def dotted(path: tuple) -> str:
    return ".".join(str(k) for k in path)


def blocks_of(doc: dict) -> dict[str, dict]:
    b = doc.get("blocks")
    return b if isinstance(b, dict) else {}


def wire_ends(doc: dict, rng: random.Random) -> dict[str, str]:
    wires = [w for w in doc.get("wires", []) if isinstance(w, str) and "->" in w]
    w = rng.choice(wires) if wires else "a.y -> b.u"
    src, dst = (s.strip() for s in w.split("->", 1))
    return {"src": src, "dst": dst, "srcb": src.split(".")[0], "dstb": dst.split(".")[0]}


def structure(fn: Callable[[random.Random, dict, Source], str]) -> Callable[..., Mutated]:
    """A structure mutation: ``fn`` changes a copy of the document and says what it did."""
    def mutate(rng: random.Random, src: Source) -> Mutated:
        doc = copy_doc(src.doc)
        detail = fn(rng, doc, src)
        return Mutated(dumps(doc).encode("utf-8"), detail)

    mutate.__doc__ = fn.__doc__
    return mutate
