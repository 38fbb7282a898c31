"""The AHV blocks' large kernels compiled once per machine, not once per diagram.

The generated equations (:mod:`ahv_blocks._model_generated`) and the 7x7 solve are most of
what numba compiles for a diagram with the AHV blocks. Called from a diagram's compiled module
as plain functions, they are compiled again with every new diagram (each diagram has its own
module and its own disk-cache entry). Given to that module as numba dispatchers with
``cache=True`` (numba's own disk cache, beside this package or in ``$NUMBA_CACHE_DIR``), they
are compiled on their first use on a machine and loaded by every later diagram, which only
links them. Being separate functions either way (they are too large to inline), the machine
code and the results are the same.

:class:`CompiledAliases` is the mapping the blocks declare as
:attr:`blocksim.Block.compiled_aliases`; it makes the dispatchers when the compiled path
first reads it, so importing the blocks never imports numba.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

_DISPATCHERS: dict[int, tuple[Callable[..., Any], Any]] = {}


def cached_dispatcher(fn: Callable[..., Any]) -> Any:
    """``numba.njit(cache=True)(fn)``, one per function in this process (``fn`` itself
    without numba, or where numba finds no writable cache folder: then the diagram's module
    compiles it, as any helper)."""
    entry = _DISPATCHERS.get(id(fn))
    if entry is not None and entry[0] is fn:
        return entry[1]
    try:
        import numba
    except ImportError:
        return fn
    try:
        disp = numba.njit(cache=True)(fn)
    except RuntimeError:  # no writable cache location: compiled with each diagram instead
        disp = fn
    _DISPATCHERS[id(fn)] = (fn, disp)
    return disp


class CompiledAliases(Mapping):
    """``{accelerator: original}`` (:attr:`blocksim.Block.compiled_aliases`) where the
    originals in ``cached`` are replaced by :func:`cached_dispatcher` on first access."""

    def __init__(self, pairs: Mapping[Callable[..., Any], Callable[..., Any]],
                 cached: Iterable[Callable[..., Any]] = ()):
        self._pairs = dict(pairs)
        self._cached = {id(f) for f in cached}
        self._resolved: dict[Callable[..., Any], Any] | None = None

    def _resolve(self) -> dict[Callable[..., Any], Any]:
        if self._resolved is None:
            self._resolved = {k: cached_dispatcher(v) if id(v) in self._cached else v
                              for k, v in self._pairs.items()}
        return self._resolved

    def __getitem__(self, key: Callable[..., Any]) -> Any:
        return self._resolve()[key]

    def __iter__(self) -> Iterator[Callable[..., Any]]:
        return iter(self._pairs)

    def __len__(self) -> int:
        return len(self._pairs)

    def merged(self, pairs: Mapping[Callable[..., Any], Callable[..., Any]],
               cached: Iterable[Callable[..., Any]] = ()) -> CompiledAliases:
        """These aliases and ``pairs`` (``cached`` among their originals), unresolved."""
        out = CompiledAliases({**self._pairs, **pairs})
        out._cached = self._cached | {id(f) for f in cached}
        return out
