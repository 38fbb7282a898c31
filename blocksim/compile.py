"""The compiled model: a flattened diagram's layout and execution plan, and its defaults.

:func:`compile_diagram` flattens and checks a diagram, schedules it and builds its frozen
:class:`~blocksim.plan.ExecutionPlan`. The :class:`CompiledModel` is the facade over it: the
names, the default values (``P``, ``x0``), and the backends, each compiled from the plan on
first use. A run never writes the model: its values live in a
:class:`~blocksim.run.context.RunContext` and each run binds the backends to its own buffers.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.backends.generated import BoundFunctions, GeneratedCode
from blocksim.backends.inlined import InlinedBackend
from blocksim.backends.interpreter import diagnose, evaluate, locate_fault
from blocksim.backends.python import generate_python
from blocksim.errors import DiagramError, FastPathError, suggest
from blocksim.library.rates import check_rate_transitions
from blocksim.model.flatten import FlatModel, flatten
from blocksim.model.graph import check_loops, port_graph, schedule
from blocksim.plan import ExecutionPlan, Layout, SignalInfo
from blocksim.run.context import RunContext, assign_param, initial_state, input_param

if TYPE_CHECKING:
    from blocksim.backends.numba.plan import FastPlan
    from blocksim.model.diagram import Diagram

#: Layout attributes the model shows as its own.
_LAYOUT_NAMES = ("blocks", "leaves", "leaf_index", "n_states", "n_outputs", "n_params",
                 "out_offset", "leaf_out", "leaf_x", "leaf_p", "gather", "leaf_in", "signals",
                 "state_slices", "state_names", "param_slices", "inputs", "stateful")


def inlining_default() -> bool:
    """Whether plans inline scalar kernels: ``$BLOCKSIM_INLINE`` (``1`` default, ``0`` off)."""
    return os.environ.get("BLOCKSIM_INLINE", "1").strip().lower() not in ("0", "false", "no",
                                                                           "off")


class CompiledModel:
    """A diagram compiled to an execution plan. Create with ``Diagram.build()``.

    Attributes:
        name, source: the diagram's name and file.
        layout, plan: the :class:`~blocksim.plan.Layout` and
            :class:`~blocksim.plan.ExecutionPlan` (frozen).
        P, x0: the default parameter vector and initial state (:meth:`set_param` edits the
            defaults; runs copy them into their own context).
        leaves, blocks, signals, state_slices, state_names, param_slices, inputs, ...: the
            layout's names and slices.
        calls: the execution schedule.
        inlining: whether the plain path runs the inlined backend (:meth:`set_inlining`).
    """

    def __init__(self, flat: FlatModel, name: str = "diagram", *, inline: bool | None = None):
        self.flat = flat
        self.name = name
        self.source = flat.source
        self.layout = Layout(flat)
        for attr in _LAYOUT_NAMES:
            setattr(self, attr, getattr(self.layout, attr))
        self.graph = port_graph(flat)
        check_loops(self.graph, flat.source or f"diagram '{name}'")
        check_rate_transitions(flat, flat.source or f"diagram '{name}'")
        self.calls = schedule(flat, self.graph)
        self.plan = ExecutionPlan(self.layout, self.calls, self.graph)
        self.P = self.layout.P0.copy()
        self.x0 = self.layout.x0.copy()
        self.inlining = inlining_default() if inline is None else bool(inline)
        self._fast: FastPlan | FastPathError | None = None
        self._defaults: tuple[bytes, bool, BoundFunctions] | None = None

    # The plain path's code is generated and compiled on first use: a run needs it, loading
    # and checking a model (``blocksim check``) does not (a quarter of the 2,000-block
    # chain's check). Two threads racing here build equal code; either is kept.
    @functools.cached_property
    def _python(self) -> GeneratedCode:
        return generate_python(self.plan, self.name)

    @functools.cached_property
    def _inlined(self) -> InlinedBackend:
        return InlinedBackend(self.plan, self.name, self._python)

    # -- run-time values -----------------------------------------------------------------------
    def context(self, params: Mapping[str, Any] | None = None,
                inputs: Mapping[str, Any] | None = None,
                x0: Mapping[str, Sequence[float]] | np.ndarray | None = None) -> RunContext:
        """The values of one run: the defaults with ``params`` (``{"block.param": v}``),
        ``inputs`` (exposed inputs' constant values) and ``x0`` (per block, or a full
        vector) applied. The model is not changed."""
        P = self.P.copy()
        for k, v in (params or {}).items():
            assign_param(self.name, self.param_slices, P, k, v, self.layout.rate_params)
        for k, v in (inputs or {}).items():
            assign_param(self.name, self.param_slices, P, input_param(self.name, self.inputs,
                                                                      k), v)
        return RunContext(P, initial_state(self.name, self.x0, self.state_slices, x0))

    # -- the backends ----------------------------------------------------------------------------
    def set_inlining(self, on: bool) -> None:
        """Run the plain path on the inlined backend (default) or one call per step.

        Both compute the same numbers; the one-call-per-step plan is the reference the tests
        compare against, and easier to read when debugging a block.
        """
        self.inlining = bool(on)

    def python_code(self, P: np.ndarray | None = None) -> GeneratedCode:
        """The plain path's generated code for parameter vector ``P`` (default ``self.P``)."""
        if not self.inlining:
            return self._python
        return self._inlined.code_for(self.P if P is None else P)

    def bind(self, P: np.ndarray | None = None) -> BoundFunctions:
        """The plain path's functions for one run with parameter vector ``P``."""
        P = self.P if P is None else P
        bound = self.python_code(P).bind(P)
        if (self.plan.hybrid or self.plan.n_guards) and bound.hit is None \
                and bound.guards is None:
            # The inlined backend writes outputs and rhs; hits and guards (called at hits
            # and after steps) come from the one-call-per-step plan, bound to the same P.
            ref = self._python.bind(P)
            bound = dataclasses.replace(bound, hit=ref.hit, guards=ref.guards)
        return bound

    @property
    def fast_plan_known(self) -> bool:
        """Whether :meth:`fast_plan` has been called on this model: its compiled plan, or the
        reason it cannot be built, is known and a call returns (or raises) at once."""
        return self._fast is not None

    def fast_plan(self, solver: str | None = None) -> FastPlan:
        """The compiled fast path of this model (:mod:`blocksim.backends.numba`), built on first
        use.

        Building generates and compiles the model's numba module, or loads it from the disk
        cache; later calls (and every run of this model) reuse it. Parameters are bound per
        run (:meth:`FastPlan.bind`), so changing them needs no rebuild. ``solver`` (the
        run's, when known) lets a cold build compile the loop that solver needs in a worker
        process meanwhile (:func:`blocksim.backends.numba.loops.compile_ahead`).

        Raises:
            FastPathError: the fast path cannot run this model (numba missing, a block not
                compilable); the reason is remembered, so a second call fails at once.
        """
        if self._fast is None:
            from blocksim.backends.numba import build_plan

            try:
                self._fast = build_plan(self.plan, self.name, solver)
            except FastPathError as err:
                self._fast = err
        if isinstance(self._fast, FastPathError):
            raise FastPathError(str(self._fast), self._fast.blocks)
        return self._fast

    # -- conveniences at the default values (one binding, refreshed when P changes) ----------
    def _default_functions(self) -> BoundFunctions:
        key = self.P.tobytes()
        d = self._defaults
        if d is None or d[0] != key or d[1] != self.inlining:
            d = (key, self.inlining, self.bind(self.P.copy()))
            self._defaults = d
        return d[2]

    def outputs(self, t: float, X: np.ndarray) -> np.ndarray:
        """Every output at (t, X) with the default parameters (a buffer: copy to keep)."""
        return self._default_functions().outputs(t, X)

    def rhs_into(self, t: float, X: np.ndarray, dX: np.ndarray) -> np.ndarray:
        """``dX = x'(t, X)`` with the default parameters."""
        return self._default_functions().rhs_into(t, X, dX)

    def rhs(self, t: float, X: np.ndarray) -> np.ndarray:
        """x' at (t, X) with the default parameters, as a new array."""
        return self._default_functions().rhs(t, X)

    @property
    def source_code(self) -> str:
        """The plain path's generated source at the default parameters."""
        return self.python_code().source

    @property
    def inlined_blocks(self) -> list[int]:
        """Leaf indices whose kernels the plain path's plan inlines (default parameters)."""
        return list(self.python_code().info["inlined_blocks"])

    @property
    def pruned_calls(self) -> list:
        """The calls left out of the right-hand side (outputs that are only logged)."""
        return list(self.plan.pruned_calls)

    # -- the interpreter: analysis and diagnosis ---------------------------------------------
    def evaluate(self, t: float, X: np.ndarray, P: np.ndarray | None = None, *,
                 input_offset: Mapping[int, np.ndarray] | None = None,
                 check: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Outputs and derivatives at (t, X); see :func:`blocksim.backends.interpreter.evaluate`."""
        return evaluate(self.plan, t, X, self.P if P is None else P,
                        input_offset=input_offset, check=check)

    def diagnose(self, t: float, X: np.ndarray,
                 P: np.ndarray | None = None) -> tuple[str, str, str] | None:
        """Where the first non-finite value appears at (t, X): (block, port, detail) or None."""
        return diagnose(self.plan, t, X, self.P if P is None else P)

    def locate_fault(self, t: float, X: np.ndarray,
                     P: np.ndarray | None = None) -> tuple[str, str, BaseException] | None:
        """Which block function raises at (t, X): (block, kind, error) or None."""
        return locate_fault(self.plan, t, X, self.P if P is None else P)

    # -- names and default values ------------------------------------------------------------
    def breakpoints(self, P: np.ndarray | None = None) -> list[float]:
        """Sorted union of the blocks' breakpoints (with parameter vector ``P``)."""
        P = self.P if P is None else P
        out: set[float] = set()
        for li, b in enumerate(self.blocks):
            out.update(float(v) for v in b.breakpoints(P[self.leaf_p[li]]))
        return sorted(v for v in out if np.isfinite(v))

    def signal(self, name: str) -> SignalInfo:
        """Look up a signal by ``block.port`` (or exposed output name), with element selection
        (``"plant.x[4]"``)."""
        return self.layout.signal(name, self.name)

    def set_param(self, name: str, value: Any) -> None:
        """Set the default value of parameter ``block.param`` (no rebuild needed)."""
        assign_param(self.name, self.param_slices, self.P, name, value, self.layout.rate_params)

    def get_param(self, name: str) -> np.ndarray:
        """Default value of ``block.param``."""
        if name not in self.param_slices:
            raise DiagramError(f"{self.name}: unknown parameter {name!r}"
                               + suggest(name, self.param_slices))
        sl, shape = self.param_slices[name]
        return self.P[sl].reshape(shape).copy()

    def set_input(self, name: str, value: Any) -> None:
        """Set the default constant value of a top-level exposed input."""
        self.set_param(input_param(self.name, self.inputs, name), value)

    def initial_state(self, overrides: Mapping[str, Sequence[float]] | None = None) -> np.ndarray:
        """The default initial state with per-block overrides ``{"block": [...]}``."""
        return initial_state(self.name, self.x0, self.state_slices, overrides)

    def summary(self) -> str:
        """One line: blocks, wires, states, execution order length."""
        from blocksim.model.flatten import Inport

        n_wires = sum(len(v) for v in self.flat.drivers.values())
        n_blocks = sum(1 for b in self.blocks if not isinstance(b, Inport))
        lay = self.layout
        # X also holds the engine's copies of sampled blocks' outputs (held between hits):
        # storage, not states, so they are counted apart
        n_held = int(lay.n_states - lay.n_block_states)
        n_disc = int(np.count_nonzero(lay.discrete_mask))
        states = f"{lay.n_block_states} states"
        if n_disc:
            states += f" ({lay.n_block_states - n_disc} continuous, {n_disc} discrete)"
        if n_held:
            states += f", {n_held} held output elements"
        return (f"{self.name}: {n_blocks} blocks, {n_wires} wired elements, {states}, "
                f"{len(self.calls)} calls in the execution order, "
                f"{self.n_outputs} output elements")


def compile_diagram(diagram: Diagram, *, name: str | None = None,
                    inline: bool | None = None) -> CompiledModel:
    """Flatten ``diagram``, check it and compile its execution plan.

    ``inline`` chooses the plain path's backend (see :meth:`CompiledModel.set_inlining`);
    ``None`` follows ``$BLOCKSIM_INLINE``.
    """
    return CompiledModel(flatten(diagram), name or diagram.name, inline=inline)
