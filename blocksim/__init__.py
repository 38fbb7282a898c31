"""blocksim: a small, fast, Simulink-like block-diagram simulation engine.

Typical use::

    import blocksim as bs
    from blocksim.library import LTI, Step, Sum, Gain

    d = bs.Diagram("loop")
    d.add("r", Step(t_step=1.0))
    ...
    d.connect("r.y -> e.u1")
    result = bs.simulate(d, t_end=10.0, solver="rk4", dt=1e-3)
    result.plot("plant.y")
"""

from __future__ import annotations

from blocksim.startup import quiet_interrupts

quiet_interrupts()  # the blocksim command: a Ctrl-C while it loads is one line, no traceback

import importlib  # noqa: E402 - loaded already (Python's import system): no delay

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing (a start-up cost)
if TYPE_CHECKING:
    from typing import Any

    from blocksim.analysis import OperatingPoint, find_operating_point, linearize
    from blocksim.analysis.loops import complementary_sensitivity, loop_transfer, sensitivity
    from blocksim.analysis.margins import loop_margins
    from blocksim.compile import CompiledModel, compile_diagram
    from blocksim.errors import (
        AlgebraicLoopError,
        BlocksimError,
        DiagramError,
        FastPathError,
        FastPathWarning,
        SimulationError,
    )
    from blocksim.model.block import Block
    from blocksim.model.diagram import Diagram
    from blocksim.model.ports import Port
    from blocksim.run.batch import BatchResult, simulate_batch
    from blocksim.run.context import RunContext
    from blocksim.run.results import SimulationResult
    from blocksim.run.settings import RunSettings
    from blocksim.run.simulate import simulate

#: Where each public name is defined. They are imported on first use (PEP 562), so that
#: ``import blocksim.cli`` stays light: the command line loads numpy and scipy inside its
#: ``main``, where a Ctrl-C is an interruption like any other, not a traceback.
EXPORTS = {
    "OperatingPoint": "blocksim.analysis", "find_operating_point": "blocksim.analysis",
    "linearize": "blocksim.analysis.linearize", "loop_transfer": "blocksim.analysis.loops",
    "sensitivity": "blocksim.analysis.loops",
    "complementary_sensitivity": "blocksim.analysis.loops",
    "loop_margins": "blocksim.analysis.margins", "CompiledModel": "blocksim.compile",
    "compile_diagram": "blocksim.compile", "AlgebraicLoopError": "blocksim.errors",
    "BlocksimError": "blocksim.errors", "DiagramError": "blocksim.errors",
    "FastPathError": "blocksim.errors", "FastPathWarning": "blocksim.errors",
    "SimulationError": "blocksim.errors", "Block": "blocksim.model.block",
    "Diagram": "blocksim.model.diagram", "Port": "blocksim.model.ports",
    "BatchResult": "blocksim.run.batch", "simulate_batch": "blocksim.run.batch",
    "RunContext": "blocksim.run.context", "SimulationResult": "blocksim.run.results",
    "RunSettings": "blocksim.run.settings", "simulate": "blocksim.run.simulate",
}


def __getattr__(name: str) -> Any:
    """A public name (imported on first use), or a subpackage such as ``blocksim.run``."""
    where = EXPORTS.get(name)
    if where is not None:
        value = getattr(importlib.import_module(where), name)
        globals()[name] = value
        return value
    if not name.startswith("__"):
        try:
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "AlgebraicLoopError", "BatchResult", "Block", "BlocksimError", "CompiledModel", "Diagram",
    "DiagramError", "FastPathError", "FastPathWarning", "OperatingPoint", "Port", "RunContext",
    "RunSettings", "SimulationError", "SimulationResult", "compile_diagram",
    "complementary_sensitivity", "find_operating_point", "linearize", "loop_margins",
    "loop_transfer", "sensitivity", "simulate", "simulate_batch", "__version__",
]
