"""Reading TOML text: the one TOML parser, line tracking and located messages.

* :func:`read_toml_text` and :func:`parse_toml_text` read a file's text and parse it (syntax
  errors name the line), for diagram and campaign files alike;
* :class:`SourceLines` finds the line of a table, a key or a string in the raw text;
* :class:`FileContext` turns a mistake into a :class:`~blocksim.files.errors.DiagramFileError`
  whose message starts with the file, the table and the line;
* :func:`parse_value` and :func:`parse_assignment` read ``--set NAME=VALUE`` values as TOML.
"""

from __future__ import annotations

import bisect
import os
import re
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from blocksim.errors import DiagramError, suggest
from blocksim.files.errors import DiagramFileError, relocate
from blocksim.files.limits import (
    MAX_FILE_BYTES,
    MAX_NESTING,
    integer_beyond_64_bits,
    nesting_line,
    too_deep,
)

#: A name a file may use for a block, a parameter, a subsystem definition.
IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _key_pattern(k: str) -> str:
    e = re.escape(k)
    return rf"(?:{e}|\"{e}\"|'{e}')"


_HEADER_START = re.compile(r"\s*\[\[?")
_HEADER_KEY = re.compile(r"\s*(?:([A-Za-z0-9_-]+)|\"((?:[^\"\\]|\\.)*)\"|'([^']*)')\s*")
_QUOTED = re.compile(r"\"(?:[^\"\\]|\\.)*\"|'[^']*'")


def _header_path(line: str) -> tuple[str, ...] | None:
    """The keys of a table header line ``[a."b c".d]`` (``None`` if it is not one)."""
    m = _HEADER_START.match(line)
    if m is None:
        return None
    pos, keys = m.end(), []
    while True:
        k = _HEADER_KEY.match(line, pos)
        if k is None:
            return None
        bare, basic, literal = k.groups()
        keys.append(bare if bare is not None else literal if literal is not None
                    else _unescape(basic))
        pos = k.end()
        if line.startswith(".", pos):
            pos += 1
        elif line.startswith("]", pos):
            return tuple(keys)
        else:
            return None


def _unescape(basic: str) -> str:
    if "\\" not in basic:
        return basic
    try:
        return tomllib.loads(f'k = "{basic}"')["k"]
    except tomllib.TOMLDecodeError:
        return basic


class SourceLines:
    """Finds the line of a table header, a key or a string in the raw text (best effort).

    Headers and quoted strings are indexed once, so that finding the line of every block and
    every wire of a large file stays linear in its size.
    """

    def __init__(self, text: str):
        self.lines = text.splitlines()
        self._headers: list[int] = [i for i, ln in enumerate(self.lines)
                                    if re.match(r"^\s*\[", ln)]
        self._paths: dict[tuple[str, ...], int] = {}
        for i in self._headers:
            path = _header_path(self.lines[i])
            if path is not None:
                self._paths.setdefault(path, i)
        self._strings: dict[str, list[int]] | None = None

    def header(self, path: tuple[str, ...]) -> int | None:
        """0-based index of the line ``[a.b.c]`` (or ``[[a.b.c]]``)."""
        if not path:
            return None
        return self._paths.get(tuple(path))

    def key(self, path: tuple[str, ...], key: str) -> int | None:
        """0-based line of ``key = ...`` inside table ``path`` (top level when empty)."""
        start = -1 if not path else self.header(path)
        if start is None:
            # The table may be written inline (``kp = { type = "Gain" }``) or with dotted keys.
            if len(path) >= 1:
                return self.key(path[:-1], path[-1])
            return None
        nxt = bisect.bisect_right(self._headers, start)
        end = self._headers[nxt] if nxt < len(self._headers) else len(self.lines)
        pat = re.compile(r"^\s*" + _key_pattern(key) + r"\s*[=.]")
        for i in range(start + 1, end):
            if pat.match(self.lines[i]):
                return i
        return start if start >= 0 else None

    def string(self, s: str, nth: int = 0, after: int | None = None) -> int | None:
        """0-based line of the ``nth`` occurrence of the quoted string ``s``."""
        if self._strings is None:
            self._strings = {}
            for i, ln in enumerate(self.lines):
                if "'" in ln or '"' in ln:
                    for m in _QUOTED.finditer(ln):
                        self._strings.setdefault(m.group(0), []).append(i)
        found = sorted([*self._strings.get(f'"{_toml_escape(s)}"', ()),
                        *self._strings.get(f"'{s}'", ())])
        if after is not None:
            found = found[bisect.bisect_left(found, after):]
        return found[nth] if nth < len(found) else None


def _toml_escape(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"')


def table_name(path: tuple[str, ...]) -> str:
    """``[a.b."c d"]``: how messages name a table."""
    return "[" + ".".join(p if IDENT.fullmatch(p) else f'"{p}"' for p in path) + "]"


@dataclass
class FileContext:
    """Where we are: a file (its name in messages, its lines, its directory).

    Every mistake found in a TOML file (diagram or campaign) is made by :meth:`error` or
    :meth:`wrap`, so messages start with the file, the table and the line.
    """

    source: str
    lines: SourceLines
    base_dir: Path

    def line(self, path: tuple[str, ...], key: str | None = None) -> int | None:
        """1-based line of ``key`` in table ``path`` (or of the table's header), if found."""
        i = self.lines.key(path, key) if key is not None else self.lines.header(path)
        if i is None and key is not None:
            i = self.lines.header(path)
        return None if i is None else i + 1

    def where(self, path: tuple[str, ...] = (), key: str | None = None,
              line: int | None = None) -> tuple[str, int | None]:
        """``("file: [table] (line n)", n)``: the location prefix of a message, and the line."""
        ln = line if line is not None else (self.line(path, key) if path or key else None)
        parts = [self.source]
        label = table_name(path) if path else ""
        if label:
            parts.append(label + (f" (line {ln})" if ln else ""))
        elif ln:
            parts.append(f"line {ln}")
        return ": ".join(parts), ln

    def error(self, msg: str, path: tuple[str, ...] = (), key: str | None = None,
              line: int | None = None) -> DiagramFileError:
        """A :class:`DiagramFileError` whose message starts with the location."""
        loc, ln = self.where(path, key, line)
        return DiagramFileError(f"{loc}: {msg}", file=self.source, line=ln)

    def wrap(self, err: DiagramError, path: tuple[str, ...] = (), key: str | None = None,
             line: int | None = None) -> DiagramFileError:
        """An engine error re-raised with this location in front (a file error unchanged)."""
        if isinstance(err, DiagramFileError):
            return err
        loc, ln = self.where(path, key, line)
        return relocate(err, loc, file=self.source, line=ln)


def read_toml_text(p: Path, source: str, kind: str, *, quiet: bool = False) -> str:
    """The UTF-8 text of a TOML file; a missing or unreadable file is a DiagramFileError.

    ``kind`` names the file in messages ("diagram", "campaign"); a missing file gets the
    nearest ``.toml`` name in its folder suggested. Only regular files of at most
    :data:`~blocksim.files.limits.MAX_FILE_BYTES` are read. ``quiet``: the file was not named
    by the user (a subsystem file), so no message quotes anything from it.
    """
    if "\0" in os.fspath(p):
        raise DiagramFileError(f"{source}: the path of the {kind} file contains a NUL byte",
                               file=source)
    try:
        # Looked at before it is opened: opening a FIFO would wait for a writer.
        if not stat.S_ISREG(os.stat(p).st_mode):
            raise DiagramFileError(f"{source}: not a regular file", file=source)
        with open(p, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        near = ""
        if p.parent.is_dir() and not quiet:
            near = suggest(p.name, [q.name for q in p.parent.glob("*.toml")])
        raise DiagramFileError(f"{source}: no such {kind} file{near}", file=source) from None
    except OSError as e:
        raise DiagramFileError(f"{source}: cannot read: {e.strerror or e}",
                               file=source) from None
    if len(raw) > MAX_FILE_BYTES:
        raise DiagramFileError(f"{source}: the file is larger than the limit of "
                               f"{MAX_FILE_BYTES} bytes", file=source)
    try:
        return raw.decode("utf-8-sig")  # a byte-order mark (some editors write one) is dropped
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise DiagramFileError(f"{source}: line {line}: not UTF-8 text ({e.reason})",
                               file=source, line=line) from None


#: tomllib's messages that quote nothing from the file (the others may name its keys).
_PLAIN_SYNTAX = re.compile(r"(Expected newline or end of document after a statement|Cannot "
                           r"overwrite a value|Escaped character is not a Unicode scalar value"
                           r"|Expected '=' after a key in a key/value pair|Expected '\]' at "
                           r"the end of a table declaration|Expected '\]\]' at the end of an "
                           r"array declaration|Invalid date or datetime|Invalid hex value"
                           r"|Invalid initial character for a key part|Invalid statement"
                           r"|Invalid value|Unclosed array|Unclosed inline table|Unescaped "
                           r"'\\' in a string|Unterminated string)")


def parse_toml_text(text: str, source: str, *, quiet: bool = False) -> dict[str, Any]:
    """The TOML document in ``text``; a syntax error is a DiagramFileError naming the line.

    Arrays and tables nested deeper than :data:`~blocksim.files.limits.MAX_NESTING` are
    refused before parsing (the parser recurses once per level). ``quiet``: the message
    never quotes the file's keys or content (a file the user did not name).
    """
    if len(text) > MAX_FILE_BYTES:
        raise DiagramFileError(f"{source}: the text is larger than the limit of "
                               f"{MAX_FILE_BYTES} bytes", file=source)
    deep = nesting_line(text)
    if deep is not None:
        raise DiagramFileError(f"{source}: line {deep}: arrays or inline tables nested deeper "
                               f"than the limit of {MAX_NESTING} levels", file=source,
                               line=deep)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        line = int(m.group(1)) if m else None
        msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(e))
        if quiet and not _PLAIN_SYNTAX.fullmatch(msg):
            msg = "not valid TOML"
        at = f"line {m.group(1)}, column {m.group(2)}: " if m else ""
        raise DiagramFileError(f"{source}: {at}TOML syntax error: {msg}", file=source,
                               line=line) from None
    except (RecursionError, MemoryError):
        raise DiagramFileError(f"{source}: the file is nested too deeply to be read",
                               file=source) from None
    path = too_deep(doc)
    if path is not None:
        where = "" if quiet else table_name(path[:4]) + (" ..." if len(path) > 4 else "") + ": "
        raise DiagramFileError(f"{source}: {where}tables or arrays nested deeper than the "
                               f"limit of {MAX_NESTING} levels", file=source)
    huge = integer_beyond_64_bits(doc)
    if huge is not None:
        path, v = huge
        line = _line_of_integer(text, v)
        # as every message names a place: "file: [table] (line n): key: ..."
        table = table_name(path[:-1][:4]) + (" ..." if len(path) > 5 else "") if len(
            path) > 1 else "top level"
        where = f" {table}" if not quiet else ""
        at = f" (line {line})" if line else ""
        key = f"{path[-1]!r}: " if path and not quiet else ""
        raise DiagramFileError(f"{source}:{where}{at}: {key}{_huge_integer(v)}", file=source,
                               line=line)
    return doc


def _huge_integer(v: int) -> str:
    return (f"an integer of {len(str(abs(v)))} digits: TOML integers are 64-bit "
            f"(-2^63 .. 2^63-1); write a float (1e100) for a larger number")


def _line_of_integer(text: str, v: int) -> int | None:
    """The line of the first literal whose digits (underscores dropped) are those of ``v``."""
    digits = str(abs(v))
    for m in re.finditer(r"[0-9][0-9_]*", text):
        if m.group(0).replace("_", "") == digits:
            return text.count("\n", 0, m.start()) + 1
    return None


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as TOML (``2``, ``1.5e-3``, ``[1, 2]``, ``"str"``, ``true``).

    A bare word that is not TOML (``rk4``) is taken as a string. Nothing is evaluated.
    """
    if nesting_line(text) is not None:
        raise DiagramError(f"value {_brief(text)}: arrays or inline tables nested deeper than "
                           f"the limit of {MAX_NESTING} levels")
    try:
        doc = tomllib.loads(f"x = {text}")
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-]*", text.strip()):
            return text.strip()
        raise DiagramError(f"value {_brief(text)} is not a TOML value (a number, true/false, a "
                           "quoted string or a [list])") from None
    if set(doc) != {"x"}:
        raise DiagramError(f"value {_brief(text)} is not a single TOML value")
    huge = integer_beyond_64_bits(doc)
    if huge is not None:
        raise DiagramError(f"value {_brief(text)}: {_huge_integer(huge[1])}")
    return doc["x"]


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse ``NAME=VALUE`` (``--set``); ``NAME`` may be dotted (``kp.k``, ``ctrl.Kp``)."""
    name, eq, value = text.partition("=")
    name = name.strip()
    if not eq or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", name):
        raise DiagramError(f"--set {_brief(text)}: expected NAME=VALUE, e.g. Kp=2.5 or kp.k=[1, 2]")
    try:
        return name, parse_value(value)
    except DiagramError as e:
        raise DiagramError(f"--set {name}=...: {e}") from None


def _brief(text: str, n: int = 60) -> str:
    """``repr(text)``, cut to about ``n`` characters for messages."""
    return repr(text) if len(text) <= n else repr(text[:n]) + f"... ({len(text)} characters)"
