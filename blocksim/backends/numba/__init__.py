"""The compiled fast path: a diagram's whole right-hand side and its integration loops in numba.

From a :class:`~blocksim.compile.CompiledModel` it generates one Python module: a straight-line
right-hand side calling the blocks' own ``outputs``/``derivatives`` functions (compiled by
numba: the same code the plain path runs), the logging outputs, sample hits and guards. The
module is cached on disk, so only the first run of a diagram pays for compilation
(:mod:`blocksim.backends.numba.cache`). The integration loops (RK4/Euler with logging,
breakpoints and non-finite detection; RK45) are compiled once per machine and call a module's
functions by address (:mod:`blocksim.backends.numba.loops`).

Use it through :func:`blocksim.simulate` (``fast="auto"``, ``True`` or ``False``) or
:meth:`blocksim.CompiledModel.fast_plan`. numba is optional (``pip install 'blocksim[fast]'``);
importing this package does not import it.

Blocks whose kernels call plain-path accelerators declare the numba-compatible originals on the
class (:attr:`blocksim.Block.compiled_aliases`).
"""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from blocksim.backends.numba.plan import FastPlan
    from blocksim.plan import ExecutionPlan

__all__ = ["FastPlan", "build_plan", "numba_available"]


def numba_available() -> bool:
    """Whether numba can be imported (without importing it)."""
    return importlib.util.find_spec("numba") is not None


def build_plan(plan: ExecutionPlan, name: str, solver: str | None = None) -> FastPlan:
    """Compile the execution plan ``plan`` of diagram ``name`` (or load it from the cache);
    see :func:`blocksim.backends.numba.plan.build_plan`.

    Prefer :meth:`blocksim.CompiledModel.fast_plan`, which builds once per model.
    """
    from blocksim.backends.numba import plan as compiled_plan

    return compiled_plan.build_plan(plan, name, solver)


def __getattr__(name: str) -> Any:
    if name == "FastPlan":
        from blocksim.backends.numba.plan import FastPlan

        return FastPlan
    raise AttributeError(name)
