"""Sample times: when a block computes.

A block is *continuous* (its outputs follow its continuous state and inputs at every time),
*discrete* with a period and an offset (its outputs change only at the sample hits
``offset + k * period`` and hold in between; its state is updated there), or *constant* (its
outputs never change). A discrete block with ``holds_outputs = False`` (a transport delay)
updates its state at its hits only but has its outputs evaluated live at every time, from
that state, ``t`` and its inputs (:attr:`blocksim.model.block.Block.holds_outputs`).
A block's rate is :attr:`blocksim.model.block.Block.sample_time`; a discrete block sets it
on the instance from its constructor arguments::

    self.sample_time = discrete(Ts)

A diagram file writes a rate as ``sample_time = [period, offset]``, a number (offset 0),
``"continuous"`` or ``"constant"`` (:func:`parse_sample_time`). See ``docs/hybrid.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from blocksim.errors import DiagramError

KINDS = ("continuous", "discrete", "constant")


@dataclass(frozen=True)
class SampleTime:
    """A rate: ``kind`` is ``"continuous"``, ``"discrete"`` or ``"constant"``; a discrete
    rate has hits at ``offset + k * period`` (``period > 0``, ``0 <= offset < period``)."""

    kind: str = "continuous"
    period: float = 0.0
    offset: float = 0.0

    @property
    def is_discrete(self) -> bool:
        """Whether the rate has sample hits."""
        return self.kind == "discrete"

    def describe(self) -> str:
        """``continuous``, ``constant`` or ``discrete (period 0.01 s, offset 0 s)``."""
        if not self.is_discrete:
            return self.kind
        return f"discrete (period {self.period:g} s, offset {self.offset:g} s)"


CONTINUOUS = SampleTime("continuous")
CONSTANT = SampleTime("constant")


def discrete(period: float, offset: float = 0.0) -> SampleTime:
    """The discrete rate with hits at ``offset + k * period``.

    Raises:
        DiagramError: ``period`` is not a finite positive number, or ``offset`` is not in
            ``[0, period)``; the message names the value.
    """
    try:
        T = float(period)
        o = float(offset)
    except (TypeError, ValueError):
        raise DiagramError(f"sample time: period and offset must be numbers, got "
                           f"{period!r} and {offset!r}") from None
    if not (math.isfinite(T) and T > 0):
        raise DiagramError(f"sample time: the period must be a finite positive number of "
                           f"seconds, got {period!r}")
    if not (math.isfinite(o) and 0.0 <= o < T):
        raise DiagramError(f"sample time: the offset must be in [0, period) = [0, {T!r}), "
                           f"got {offset!r}")
    return SampleTime("discrete", T, o)


def parse_sample_time(value: Any, where: str) -> SampleTime:
    """A rate from a file's value: ``[period, offset]``, a number (offset 0),
    ``"continuous"`` or ``"constant"``.

    Raises:
        DiagramError: naming ``where`` (the file, line and block) and the value.
    """
    if isinstance(value, SampleTime):
        return value
    try:
        if isinstance(value, str):
            word = value.strip().lower()
            if word == "continuous":
                return CONTINUOUS
            if word == "constant":
                return CONSTANT
            raise DiagramError(f"unknown sample time {value!r}; write [period, offset], a "
                               "period, \"continuous\" or \"constant\"")
        if isinstance(value, bool):
            raise DiagramError(f"a sample time cannot be {value!r}")
        if isinstance(value, (int, float)):
            return discrete(value)
        if isinstance(value, (list, tuple)) and len(value) in (1, 2) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return discrete(*value)
        raise DiagramError(f"a sample time is [period, offset], a period, \"continuous\" or "
                           f"\"constant\", got {value!r}")
    except DiagramError as err:
        raise DiagramError(f"{where}: {err}") from None


#: The fixed-step methods of a continuous subsystem or block run at a sample time.
METHODS = ("rk4", "euler")


def check_method(method: Any, where: str) -> str:
    """``method`` if it is one of :data:`METHODS`, else a :class:`DiagramError` naming
    ``where``."""
    if method not in METHODS:
        raise DiagramError(f"{where}: unknown method {method!r} for a sampled subsystem; "
                           f"choose one of {', '.join(METHODS)}")
    return str(method)


__all__ = ["CONSTANT", "CONTINUOUS", "KINDS", "METHODS", "SampleTime", "check_method",
           "discrete", "parse_sample_time"]
