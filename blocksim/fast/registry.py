"""Compiled aliases: plain-path accelerators and the numba-compatible functions they stand for.

A kernel may call a helper that exists only to make the plain Python path fast, for example a
copy of generated equations re-bound to the :mod:`math` module, or ``array.tolist()``. numba
cannot compile those, but each has a numba-compatible original computing the same thing. The
compiled path substitutes the original wherever a kernel refers to the accelerator (as a
global, a closure variable or an attribute of a module or namespace it refers to)::

    from blocksim.fast import register_compiled_alias
    register_compiled_alias(plain_kernels.rhs, generated_model.rhs)

or, on the accelerator's definition, ``@compiled_as(original)``. This module does not import
numba: registering costs a dictionary entry, whether or not the fast path is ever used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

# id(plain function) -> (plain function, compiled counterpart). Keyed by identity (functions
# compare by identity anyway); the plain function is kept so that its id is never reused.
_ALIASES: dict[int, tuple[Any, Any]] = {}


def register_compiled_alias(plain_fn: Callable[..., Any], compiled_fn: Callable[..., Any]
                            ) -> None:
    """On the compiled path, call ``compiled_fn`` wherever a kernel calls ``plain_fn``.

    ``compiled_fn`` is a plain Python function written in numba's subset (it is compiled
    with the kernels) or a numba dispatcher. Both must compute the same values: the fast and
    plain paths are tested to agree to round-off.
    """
    if not callable(plain_fn) or not callable(compiled_fn):
        raise TypeError("register_compiled_alias needs two callables")
    _ALIASES[id(plain_fn)] = (plain_fn, compiled_fn)


def compiled_as(compiled_fn: Callable[..., Any]) -> Callable[[F], F]:
    """Decorator form of :func:`register_compiled_alias`: ``@compiled_as(original)``."""

    def decorate(plain_fn: F) -> F:
        register_compiled_alias(plain_fn, compiled_fn)
        return plain_fn

    return decorate


def compiled_alias_of(obj: Any) -> Any | None:
    """The registered compiled counterpart of ``obj``, or ``None``."""
    entry = _ALIASES.get(id(obj))
    if entry is not None and entry[0] is obj:
        return entry[1]
    return None
