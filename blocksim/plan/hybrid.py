"""The hybrid-time parts of an execution plan: rates, held outputs, hit and update steps.

A discrete leaf (``block.sample_time`` discrete) has two output variants:

* between hits, a *held* step: an ordinary output step whose kernel copies the leaf's held
  outputs (engine-owned storage in ``X``, :attr:`Layout.leaf_held`) into ``Y``; it reads no
  input, so a discrete block never closes an algebraic loop between hits;
* at its hits, the *live* step: the block's own output kernel, reading its inputs.

A discrete leaf whose block sets ``holds_outputs = False`` (:attr:`Layout.leaf_live`, a
transport delay) has only the live step, in :attr:`ExecutionPlan.output_steps` and, always
live (``rate == -1``), in :attr:`HybridPlan.hit_steps`: its outputs follow ``t`` and its
states between hits, its states still change only at its hits, and it has no held storage.

Its states and held outputs have zero derivative (zero steps in the right-hand side), so the
continuous solvers carry them unchanged. At a hit (see ``docs/hybrid.md``, "Semantics"), the
backends' ``hit`` function evaluates :attr:`HybridPlan.hit_steps` in schedule order (live for
the due leaves, held for the others, every continuous step as usual), latches the live
values into the held storage, then computes every due leaf's update
(:attr:`HybridPlan.update_steps`) and writes them all.

The kernels below are ordinary blocks' kernels as far as every backend is concerned
(numba-compatible, in-place).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UPDATES = "updates"
GUARDS = "guards"


def held_outputs_into(t, x, u, p, y):  # noqa: ANN001, ANN201 - a kernel (numba's subset)
    """Between hits, a discrete leaf's outputs are its held values (``x`` = their storage)."""
    for i in range(len(y)):
        y[i] = x[i]


def zero_derivatives_into(t, x, u, p, dx):  # noqa: ANN001, ANN201 - a kernel
    """Discrete states and held outputs do not move between hits."""
    for i in range(len(dx)):
        dx[i] = 0.0


EMPTY_INDEX = np.zeros(0, dtype=np.intp)
EMPTY_INDEX.setflags(write=False)


@dataclass(frozen=True)
class Rate:
    """One sample rate of a plan: hits at ``offset + k * period``; ``leaves`` the leaf
    indices of that rate and ``labels`` their names."""

    period: float
    offset: float
    leaves: tuple[int, ...]
    labels: tuple[str, ...]

    def describe(self) -> str:
        """``period 0.01 s, offset 0 s (ctrl, delay)``."""
        return (f"period {self.period:g} s, offset {self.offset:g} s "
                f"({', '.join(self.labels)})")


@dataclass(frozen=True)
class Latch:
    """Copy ``size`` values from ``Y[src]`` to the held storage ``X[dst]`` after a live
    output step."""

    dst: int
    src: int
    size: int


@dataclass(frozen=True)
class HitStep:
    """One output evaluation at a hit: ``step`` (live kernel) and, for a discrete leaf, its
    rate (index into :attr:`HybridPlan.rates`), the held step used when the rate is not due
    and where the live values are latched. ``rate == -1``: always live, a continuous leaf
    or a discrete leaf that does not hold its outputs (``Layout.leaf_live``)."""

    step: object  # blocksim.plan.steps.Step (no import cycle: steps imports this module)
    rate: int
    held: object | None
    latch: tuple[Latch, ...]


@dataclass(frozen=True)
class Guard:
    """A leaf's guards: ``step`` (kind :data:`GUARDS`, its values at ``G[first:first+n]``),
    their directions and whether each is terminal."""

    step: object
    first: int
    n: int
    directions: tuple[int, ...]
    names: tuple[str, ...]
    terminal: tuple[bool, ...]


def collect_rates(blocks: tuple, leaves: tuple[str, ...], rates: tuple) -> tuple[Rate, ...]:
    """The distinct discrete rates of the leaves (``rates``: each leaf's), sorted by
    (period, offset)."""
    by: dict[tuple[float, float], list[int]] = {}
    for li, b in enumerate(blocks):
        b.check_hybrid(leaves[li])
        st = rates[li]
        if st.is_discrete:
            by.setdefault((st.period, st.offset), []).append(li)
    return tuple(Rate(T, o, tuple(lis), tuple(leaves[i] for i in lis))
                 for (T, o), lis in sorted(by.items()))


def rate_of(rates: tuple[Rate, ...], li: int) -> int:
    """The index of the rate of leaf ``li``, or -1."""
    for r, rate in enumerate(rates):
        if li in rate.leaves:
            return r
    return -1


@dataclass(frozen=True)
class SampledGroup:
    """Continuous leaves run at a sample time (a sampled subsystem, or one block): at each
    hit of ``rate`` their states advance by one step of ``method`` over ``period``, the
    inputs from outside held at their values at the hit.

    ``output_steps``: the group's live output steps (schedule order), re-evaluated at every
    stage; ``derivative_steps``: its leaves' own derivative steps; ``states``: their slices
    of ``X``."""

    name: str
    rate: int
    method: str
    period: float
    output_steps: tuple
    derivative_steps: tuple
    states: tuple[slice, ...]


def group_names(layout: object) -> list[str]:
    """The sampled groups of a layout, in leaf order."""
    out: list[str] = []
    for li, g in enumerate(layout.leaf_group):  # type: ignore[attr-defined]
        if g and layout.leaf_method[li] and g not in out:  # type: ignore[attr-defined]
            out.append(g)
    return out


__all__ = ["GUARDS", "UPDATES", "Guard", "HitStep", "Latch", "Rate", "SampledGroup",
           "collect_rates", "group_names",
           "held_outputs_into", "rate_of", "zero_derivatives_into"]
