"""Parameter kinds: what a block parameter accepts from a diagram file.

A :class:`Kind` checks and normalises one TOML value (``convert``) or raises :class:`Mismatch`
saying what was expected. :func:`kind_of_annotation` and :func:`kind_of_default` derive the kind
from a factory's signature, so a block type's schema needs no declaration of its own.
"""

from __future__ import annotations

import inspect
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np


class Mismatch(Exception):
    """A value does not fit a kind; the caller turns it into a located DiagramError."""


def describe_value(v: Any) -> str:
    """``the integer 3``, ``the string 'x'``, ``a list of 2 elements``: a value in messages."""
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
    raise Mismatch(f"a plain value (number, string, boolean, list or table), got "
                    f"{describe_value(v)}")


class NumberKind(Kind):
    """A float (integers are accepted and converted)."""

    text = "a number"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise Mismatch(self.text)
        return float(v)


class LooseNumberKind(Kind):
    """An int or float kept as given (unannotated parameter with a numeric default)."""

    text = "a number"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise Mismatch(self.text)
        return v


class IntKind(Kind):
    """An integer (a float with an integral value is accepted)."""

    text = "an integer"

    def convert(self, v: Any) -> Any:
        if isinstance(v, bool):
            raise Mismatch(self.text)
        if isinstance(v, int):
            return v
        if isinstance(v, float) and v.is_integer():
            return int(v)
        raise Mismatch(self.text)


class BoolKind(Kind):
    """``true`` or ``false``."""

    text = "a boolean (true or false)"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, bool):
            raise Mismatch(self.text)
        return v


class StrKind(Kind):
    """A string."""

    text = "a string"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, str):
            raise Mismatch(self.text)
        return v


class ChoiceKind(Kind):
    """One of a fixed set of literal values (``typing.Literal``)."""

    def __init__(self, values: Sequence[Any]):
        self.values = list(values)
        self.text = "one of " + ", ".join(repr(x) for x in self.values)

    def convert(self, v: Any) -> Any:
        if v not in self.values or isinstance(v, bool) != any(isinstance(x, bool)
                                                              for x in self.values):
            raise Mismatch(self.text)
        return v


class ListKind(Kind):
    """A list whose elements are of one kind."""

    def __init__(self, item: Kind):
        self.item = item
        self.text = "a list" if isinstance(item, AnyKind) else f"a list of {_plural(item)}"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, list):
            raise Mismatch(self.text)
        out = []
        for i, x in enumerate(v):
            try:
                out.append(self.item.convert(x))
            except Mismatch:
                raise Mismatch(f"{self.text}; element {i} is {describe_value(x)}") from None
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
                raise Mismatch(f"{self.text} with rows of equal length") from None
        return v


def _numbers_only(v: Any, text: str) -> None:
    if isinstance(v, list):
        for x in v:
            _numbers_only(x, text)
    elif isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Mismatch(f"{text}; found {describe_value(v)}")


class TableKind(Kind):
    """A TOML table (inline ``{a = 1}`` or a sub-table) with string keys and typed values."""

    def __init__(self, value: Kind):
        self.value = value
        self.text = "a table" if isinstance(value, AnyKind) else \
            f"a table of {_plural(value)}"

    def convert(self, v: Any) -> Any:
        if not isinstance(v, dict):
            raise Mismatch(self.text)
        out = {}
        for k, x in v.items():
            try:
                out[k] = self.value.convert(x)
            except Mismatch:
                raise Mismatch(f"{self.text}; key {k!r} is {describe_value(x)}") from None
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
            except Mismatch:
                continue
        raise Mismatch(self.text)


class AnyKind(Kind):
    """Any plain TOML value."""


class UnsupportedKind(Kind):
    """A Python-only parameter (a callable, an object): it cannot come from a file."""

    def __init__(self, what: str):
        self.text = f"a Python {what}, which a diagram file cannot give"

    def convert(self, v: Any) -> Any:
        raise Mismatch(self.text)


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
