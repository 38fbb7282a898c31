"""Analysis points: where a linearisation perturbs, measures and cuts a diagram.

A point is named like a signal: a block output port (``"sat.y"``), an element of one
(``"plant.x[2]"``), an exposed input (``"r"``) or, for perturbations and openings, a block
input port (``"plant.u"``, which reaches that block only).

* an **input** adds a perturbation ``d`` to the signal after the block computed it: every
  reader sees ``y + d``;
* an **output** measures the signal as the block computed it (before any perturbation added
  at the same point and before an opening), as Simulink's open-loop output does;
* an **opening** cuts the signal: its readers get ``0`` (plus any perturbation there). The
  measured value at an opened point is still the block's own value, so ``inputs=[p]``,
  ``outputs=[p]``, ``openings=[p]`` gives the map around the broken loop.

:func:`evaluate_points` walks the plan's steps with these modifications; the Jacobian of the
same map is :func:`blocksim.analysis.jacobian.point_jacobian`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from blocksim.errors import DiagramError, suggest
from blocksim.model.selection import parse_selection
from blocksim.plan import ExecutionPlan

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel

#: Kinds of perturbed places: an element of ``Y`` (all readers) or of one leaf's ``u``.
SIGNAL, PORT = "signal", "port"


@dataclass(frozen=True)
class Place:
    """Scalar elements named by one point: ``kind`` :data:`SIGNAL` (``index`` into ``Y``)
    or :data:`PORT` (``leaf``, ``index`` into that leaf's ``u``); ``names`` one per element."""

    kind: str
    leaf: int
    index: np.ndarray
    names: tuple[str, ...]


@dataclass(frozen=True)
class Points:
    """Resolved analysis points of one linearisation.

    Attributes:
        inputs: perturbed places, in order; their elements are the columns of ``B`` and ``D``.
        outputs: indices into ``Y`` measured (rows of ``C`` and ``D``); ``output_names``.
        open_signals: indices into ``Y`` cut for every reader.
        open_ports: leaf -> indices into its ``u`` cut.
    """

    inputs: tuple[Place, ...]
    outputs: np.ndarray
    output_names: tuple[str, ...]
    open_signals: np.ndarray
    open_ports: dict[int, np.ndarray]

    @property
    def input_names(self) -> list[str]:
        """One name per perturbed scalar element."""
        return [n for pl in self.inputs for n in pl.names]

    @property
    def n_inputs(self) -> int:
        """Number of perturbed scalar elements."""
        return sum(pl.index.size for pl in self.inputs)


def _split(name: str) -> tuple[str, str | None]:
    if name.endswith("]") and "[" in name:
        base, _, rest = name.partition("[")
        return base, rest[:-1]
    return name, None


def _labels(base: str, size: int, pick: Sequence[int] | None) -> tuple[str, ...]:
    if pick is not None:
        return tuple(f"{base}[{j}]" for j in pick)
    return (base,) if size == 1 else tuple(f"{base}[{j}]" for j in range(size))


def resolve_place(model: CompiledModel, name: str, what: str) -> Place:
    """The elements a point name stands for (``what`` names the role in errors)."""
    base, sel = _split(name)
    if base in model.inputs:  # an exposed input: the output of its Inport leaf
        li = model.inputs[base]
        sl = model.leaf_out[li]
        idx, kind, leaf = np.arange(sl.start, sl.stop), SIGNAL, -1
    elif base in model.signals:
        idx, kind, leaf = np.asarray(model.signals[base].index, dtype=np.intp), SIGNAL, -1
    else:
        blk, _, port = base.rpartition(".")
        if blk not in model.leaf_index:
            cands = [*model.inputs, *model.signals,
                     *(f"{model.leaves[i]}.{p}" for i, b in enumerate(model.blocks)
                       for p in b.input_ports)]
            raise DiagramError(f"linearize: unknown {what} {base!r}" + suggest(base, cands))
        li = model.leaf_index[blk]
        if port not in model.leaf_in[li]:
            ports = [*model.leaf_in[li], *model.blocks[li].output_ports]
            raise DiagramError(f"linearize: block {blk!r} has no input port {port!r} (nor an "
                               f"output port of that name) for the {what} {name!r}"
                               + suggest(port, ports))
        s = model.leaf_in[li][port]
        idx, kind, leaf = np.arange(s.start, s.stop), PORT, li
    size, pick = idx.size, None
    if sel is not None:
        pick = list(parse_selection(sel, idx.size, f"linearize {what} {name!r}"))
        idx = idx[pick]
    return Place(kind, leaf, np.asarray(idx, dtype=np.intp), _labels(base, size, pick))


def resolve_points(model: CompiledModel, inputs: Sequence[str] = (),
                   outputs: Sequence[str] = (), openings: Sequence[str] = ()) -> Points:
    """Resolve the names of inputs, outputs and openings (unknown names raise
    :class:`~blocksim.errors.DiagramError` with the nearest known names)."""
    ins = tuple(resolve_place(model, n, "input") for n in inputs)
    out_idx: list[int] = []
    out_names: list[str] = []
    for n in outputs:
        pl = resolve_place(model, n, "output")
        if pl.kind == PORT:
            raise DiagramError(f"linearize: output {n!r} is an input port; measure the signal "
                               "that drives it (a block output port)")
        out_idx.extend(pl.index.tolist())
        out_names.extend(pl.names)
    open_sig: list[int] = []
    open_ports: dict[int, list[int]] = {}
    for n in openings:
        pl = resolve_place(model, n, "opening")
        if pl.kind == SIGNAL:
            open_sig.extend(pl.index.tolist())
        else:
            open_ports.setdefault(pl.leaf, []).extend(pl.index.tolist())
    return Points(ins, np.array(out_idx, dtype=np.intp), tuple(out_names),
                  np.unique(np.array(open_sig, dtype=np.intp)),
                  {k: np.unique(np.array(v, dtype=np.intp)) for k, v in open_ports.items()})


@dataclass(frozen=True)
class Injection:
    """The per-evaluation form of :class:`Points` with a perturbation vector ``d``."""

    signal_add: np.ndarray  # added to Y after each store
    keep: np.ndarray  # 1.0, or 0.0 where a signal is cut
    port_add: dict[int, np.ndarray]  # leaf -> added to its u
    port_keep: dict[int, np.ndarray]  # leaf -> 1.0, or 0.0 where an input element is cut


def injection(plan: ExecutionPlan, pts: Points, d: np.ndarray) -> Injection:
    """The additive perturbations and cut masks for perturbation ``d`` at ``pts.inputs``."""
    lay = plan.layout
    sig = np.zeros(lay.n_outputs)
    keep = np.ones(lay.n_outputs)
    keep[pts.open_signals] = 0.0
    padd: dict[int, np.ndarray] = {}
    pkeep: dict[int, np.ndarray] = {}
    for li, idx in pts.open_ports.items():
        pkeep.setdefault(li, np.ones(lay.gather[li].size))[idx] = 0.0
    k = 0
    for pl in pts.inputs:
        v = d[k:k + pl.index.size]
        k += pl.index.size
        if pl.kind == SIGNAL:
            np.add.at(sig, pl.index, v)
        else:
            np.add.at(padd.setdefault(pl.leaf, np.zeros(lay.gather[pl.leaf].size)), pl.index, v)
    return Injection(sig, keep, padd, pkeep)


def evaluate_points(plan: ExecutionPlan, t: float, X: np.ndarray, P: np.ndarray, pts: Points,
                    d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Y_src, Y, dX)`` at (t, X) with perturbation ``d`` at the points' inputs and their
    openings cut: ``Y_src`` as the blocks computed it (what outputs measure), ``Y`` as the
    readers see it."""
    lay = plan.layout
    inj = injection(plan, pts, d)
    Ysrc = np.zeros(lay.n_outputs)
    Y = np.zeros(lay.n_outputs)
    dX = np.zeros(lay.n_states)

    def u_of(li: int, gather: np.ndarray) -> np.ndarray:
        u = Y[gather]
        if li in inj.port_keep:
            u = u * inj.port_keep[li]
        if li in inj.port_add:
            u = u + inj.port_add[li]
        return u

    for step in plan.output_steps:
        li = step.leaf
        y = np.asarray(step.full_kernel(t, X[step.x], u_of(li, step.u), P[step.p]),
                       dtype=float).reshape(-1)
        base = lay.leaf_out[li].start
        for p in step.ports:
            o = lay.out_offset[(li, p)]
            sl = slice(o, o + step.block.output_ports[p].size)
            Ysrc[sl] = y[o - base:sl.stop - base]
            Y[sl] = Ysrc[sl] * inj.keep[sl] + inj.signal_add[sl]
    for step in plan.derivative_steps:
        dX[step.x] = step.full_kernel(t, X[step.x], u_of(step.leaf, step.u), P[step.p])
    return Ysrc, Y, dX


__all__ = ["PORT", "SIGNAL", "Injection", "Place", "Points", "evaluate_points", "injection",
           "resolve_place", "resolve_points"]
