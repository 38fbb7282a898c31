"""Generated Python functions and their per-run binding.

The Python backends write a plan as source once, compile it once, and bind it to a run's
values: every run gets its own parameter containers and buffers, so two runs of one model
(in two threads, say) never share mutable state. Binding executes the compiled code object
in a fresh namespace: a dictionary copy and a few small allocations, no code generation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

EMPTY = np.zeros(0)
EMPTY.setflags(write=False)


class LayoutError(RuntimeError):
    """A block function returned the wrong number of values (found by fault location)."""


def as_list(v: Any) -> list:
    """An array kernel's result as a list of Python floats."""
    return v.tolist() if hasattr(v, "tolist") else [float(e) for e in v]


@dataclass(frozen=True)
class Buffer:
    """A per-run buffer of the generated code: ``n`` zeros, a list or a float64 array."""

    n: int
    as_list: bool

    def make(self) -> list | np.ndarray:
        """A new buffer."""
        return [0.0] * self.n if self.as_list else np.zeros(self.n)


@dataclass(frozen=True)
class ParamRef:
    """A per-run parameter container: the slice ``sl`` of ``P``, as a list or an array view."""

    sl: slice
    as_list: bool


@dataclass
class GeneratedCode:
    """Source compiled once; :meth:`bind` makes a run's functions from it.

    Attributes:
        source: the generated source (for reading and debugging).
        static: names the code reads that never change (kernels, helpers, constants).
        buffers: per-run buffers by name; ``params``: per-run parameter containers by name.
        outputs_buffer: the name of the ``Y`` array the generated ``outputs`` fills.
        functions: the names of the functions the source defines, in the order bound.
    """

    source: str
    filename: str
    static: dict[str, Any]
    buffers: dict[str, Buffer] = field(default_factory=dict)
    params: dict[str, ParamRef] = field(default_factory=dict)
    n_outputs: int = 0
    functions: tuple[str, ...] = ("outputs", "rhs", "rhs_new")
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.code = compile(self.source, self.filename, "exec")

    def bind(self, P: np.ndarray) -> BoundFunctions:
        """The functions of one run with parameter vector ``P`` (read, never written)."""
        env = dict(self.static)
        for name, buf in self.buffers.items():
            env[name] = buf.make()
        for name, ref in self.params.items():
            env[name] = P[ref.sl].tolist() if ref.as_list else P[ref.sl]
        Y = np.zeros(self.n_outputs)
        env["Y"] = Y
        exec(self.code, env)  # our own generated source: names, integers, kernels' code
        outputs, rhs, rhs_new = (env[f] for f in self.functions)
        return BoundFunctions(outputs, rhs, rhs_new, Y, self, env.get("hit"), env.get("guards"))


@dataclass(frozen=True)
class BoundFunctions:
    """A run's plain-path functions.

    Attributes:
        outputs: ``outputs(t, X) -> Y`` (every output; ``Y`` is this binding's buffer).
        rhs_into: ``rhs_into(t, X, dX) -> dX``.
        rhs: ``rhs(t, X) -> new array`` (what scipy's solvers want).
        Y: the output buffer ``outputs`` fills.
        code: the :class:`GeneratedCode` bound.
        hit: ``hit(t, X, due)`` for a plan with sample rates (:mod:`blocksim.plan.hybrid`),
            else ``None``; ``guards``: ``guards(t, X, G) -> G`` for a plan with guards.
    """

    outputs: Callable[[float, np.ndarray], np.ndarray]
    rhs_into: Callable[[float, np.ndarray, np.ndarray], np.ndarray]
    rhs: Callable[[float, np.ndarray], np.ndarray]
    Y: np.ndarray
    code: GeneratedCode
    hit: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None = None
    guards: Callable[[float, np.ndarray, np.ndarray], np.ndarray] | None = None


__all__ = ["EMPTY", "BoundFunctions", "Buffer", "GeneratedCode", "LayoutError", "ParamRef",
           "as_list"]
