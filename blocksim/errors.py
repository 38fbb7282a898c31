"""Error types.

Every mistake in how a diagram is put together is a :class:`DiagramError` (raised at build
time, before anything runs); trouble during a run is a :class:`SimulationError`, which carries
the partial result so nothing computed is lost.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any


class BlocksimError(Exception):
    """Base of all blocksim errors."""


class DiagramError(BlocksimError):
    """A diagram is malformed: unknown names, miswired ports, bad parameters, loops, files."""


class AlgebraicLoopError(DiagramError):
    """A cycle of direct-feedthrough ports; ``cycle`` lists every port of it, in order."""

    def __init__(self, message: str, cycle: list[str]):
        super().__init__(message)
        self.cycle = cycle


class SimulationError(BlocksimError):
    """A run failed (non-finite value, singular matrix, solver failure).

    ``result`` holds everything computed up to the failure, ``time`` the failure time and
    ``block``/``port`` the place it was detected, where known.
    """

    def __init__(
        self,
        message: str,
        *,
        result: Any = None,
        time: float | None = None,
        block: str | None = None,
        port: str | None = None,
    ):
        super().__init__(message)
        self.result = result
        self.time = time
        self.block = block
        self.port = port


class FastPathError(BlocksimError):
    """The compiled fast path was required (``fast=True``) but cannot run this diagram.

    ``blocks`` names the blocks that held it back (empty when the reason is elsewhere, such
    as numba not being installed).
    """

    def __init__(self, message: str, blocks: Iterable[str] = ()):
        super().__init__(message)
        self.blocks = list(blocks)


class FastPathWarning(UserWarning):
    """``fast="auto"`` fell back to the plain path although numba is installed."""


def suggest(name: str, candidates: Iterable[str], *, list_known: bool = True) -> str:
    """A ``" (did you mean 'x'?)"`` suffix naming the closest candidates; without a close one,
    ``" (known: a, b, ...)"`` (the first 12), or ``""`` when ``list_known`` is false (for a
    message that lists the candidates itself)."""
    cands = list(candidates)
    close = difflib.get_close_matches(name, cands, n=3, cutoff=0.5)
    if not close:
        return f" (known: {', '.join(sorted(cands)[:12])})" if cands and list_known else ""
    if len(close) == 1:
        return f" (did you mean '{close[0]}'?)"
    return " (did you mean " + " or ".join(f"'{c}'" for c in close) + "?)"
