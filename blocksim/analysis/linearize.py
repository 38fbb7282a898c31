"""Linearisation of a compiled diagram at analysis points, to ``control.StateSpace``.

Inputs, outputs and loop openings are analysis points (:mod:`blocksim.analysis.points`): any
signal (``"sat.y"``, ``"plant.x[4]"``), an exposed input (``"r"``) or, as an input or an
opening, a block input port (``"plant.u"``: that block only). A closed diagram with no
external inputs linearises too.

The matrices come from the chain rule over the plan with each block's own Jacobian
(:mod:`blocksim.analysis.jacobian`), central differences for the blocks that declare none;
``method="differences"`` differentiates the whole diagram numerically instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.analysis.jacobian import point_jacobian
from blocksim.analysis.points import Points, evaluate_points, resolve_points
from blocksim.compile import CompiledModel
from blocksim.errors import DiagramError, suggest
from blocksim.model.diagram import Diagram

if TYPE_CHECKING:
    import control

METHODS = ("exact", "differences")


@dataclass
class IOMap:
    """How a list of input names maps onto perturbations: one name per scalar element and
    the resolved :class:`~blocksim.analysis.points.Points`."""

    names: list[str]
    points: Points

    @property
    def size(self) -> int:
        """Number of scalar inputs."""
        return len(self.names)


def resolve_inputs(model: CompiledModel, inputs: Sequence[str]) -> IOMap:
    """Resolve input names (exposed inputs, signals or block input ports)."""
    pts = resolve_points(model, inputs)
    return IOMap(pts.input_names, pts)


def output_index(model: CompiledModel, outputs: Sequence[str]) -> tuple[np.ndarray, list[str]]:
    """Positions in ``Y`` of ``outputs`` and their element names (``x[0]``, ``x[1]``...)."""
    pts = resolve_points(model, outputs=outputs)
    return pts.outputs, list(pts.output_names)


def model_of(system: Diagram | CompiledModel) -> CompiledModel:
    """The compiled model of a diagram (built) or the model itself."""
    return system.build() if isinstance(system, Diagram) else system


def parameter_vector(model: CompiledModel, params: Mapping[str, Any] | None = None,
                     input_values: Mapping[str, Any] | None = None) -> np.ndarray:
    """The model's default ``P`` with ``params`` and exposed ``input_values`` applied."""
    for k in input_values or {}:
        if k not in model.inputs:
            raise DiagramError(f"linearize: unknown input {k!r}" + suggest(k, model.inputs))
    return model.context(params, input_values).P


@dataclass(frozen=True)
class Operating:
    """Where to linearise: time, state, parameter vector and constant offsets at inputs."""

    t: float
    x: np.ndarray
    P: np.ndarray
    bias_points: Sequence[str] = ()
    bias: np.ndarray = field(default_factory=lambda: np.zeros(0))


def operating(model: CompiledModel, op: Any, t: float, params: Mapping[str, Any] | None,
              input_values: Mapping[str, Any] | None) -> Operating:
    """Resolve ``op``: a state (full vector or per block), ``None`` (the initial state) or an
    :class:`~blocksim.analysis.trim.OperatingPoint` (its state, time, parameters and input
    values)."""
    if hasattr(op, "x") and hasattr(op, "u") and hasattr(op, "inputs"):
        merged = {**(getattr(op, "params", None) or {}), **(params or {})}
        return Operating(float(getattr(op, "t", t)), np.asarray(op.x, dtype=float).copy(),
                         parameter_vector(model, merged, input_values), tuple(op.inputs),
                         np.asarray(op.u, dtype=float).reshape(-1))
    x = (np.asarray(op, dtype=float).reshape(-1).copy() if isinstance(op, np.ndarray)
         else model.initial_state(op))
    if x.size != model.n_states:
        raise DiagramError(f"linearize: the state has {x.size} elements, '{model.name}' has "
                           f"{model.n_states}")
    return Operating(float(t), x, parameter_vector(model, params, input_values))


def linear_matrices(model: CompiledModel, where: Operating, inputs: Sequence[str] = (),
                    outputs: Sequence[str] = (), openings: Sequence[str] = (), *,
                    method: str = "exact", eps: float = 1e-6
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Points,
                               dict[str, list[str]]]:
    """``A, B, C, D``, the resolved points and the Jacobian sources at ``where``."""
    if method not in METHODS:
        raise DiagramError(f"linearize: method must be one of {METHODS}, got {method!r}")
    pts = resolve_points(model, [*inputs, *where.bias_points], outputs, openings)
    m_user = resolve_points(model, inputs).n_inputs
    d0 = np.zeros(pts.n_inputs)
    d0[m_user:] = where.bias
    if method == "exact":
        A, B, C, D, sources = point_jacobian(model.plan, where.t, where.x, where.P, pts, d=d0,
                                             eps=eps)
    else:
        A, B, C, D = _differences(model, where, pts, d0, eps)
        sources = {"exact": [], "finite_differences": list(model.leaves)}
    B, D = B[:, :m_user], D[:, :m_user]
    pts = Points(pts.inputs[:len(inputs)], pts.outputs, pts.output_names, pts.open_signals,
                 pts.open_ports)
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise DiagramError(f"linearize: non-finite derivatives at the operating point of "
                           f"'{model.name}' (check the state and parameters)")
    return A, B, C, D, pts, sources


def _differences(model: CompiledModel, where: Operating, pts: Points, d0: np.ndarray,
                 eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Central differences of the whole diagram (the reference of the chain rule)."""
    n, m = model.n_states, pts.n_inputs
    x0 = where.x
    Ysrc0, Y0, _ = evaluate_points(model.plan, where.t, x0, where.P, pts, d0)
    mats = np.zeros((n, n)), np.zeros((n, m)), np.zeros((pts.outputs.size, n)), np.zeros(
        (pts.outputs.size, m))
    ref = np.abs(np.concatenate([Y0[pl.index] if pl.kind == "signal" else
                                 Y0[model.gather[pl.leaf][pl.index]] for pl in pts.inputs])
                 ) if m else np.zeros(0)
    for j in range(n + m):
        h = eps * max(1.0, abs(x0[j]) if j < n else float(ref[j - n]))
        xp, xm, dp, dm = x0.copy(), x0.copy(), d0.copy(), d0.copy()
        if j < n:
            xp[j] += h
            xm[j] -= h
        else:
            dp[j - n] += h
            dm[j - n] -= h
        Yp, _, fp = evaluate_points(model.plan, where.t, xp, where.P, pts, dp)
        Ym, _, fm = evaluate_points(model.plan, where.t, xm, where.P, pts, dm)
        col_f, col_y = (fp - fm) / (2 * h), (Yp[pts.outputs] - Ym[pts.outputs]) / (2 * h)
        if j < n:
            mats[0][:, j], mats[2][:, j] = col_f, col_y
        else:
            mats[1][:, j - n], mats[3][:, j - n] = col_f, col_y
    return mats


def linearize(
    system: Diagram | CompiledModel,
    x: Any = None,
    *,
    inputs: Sequence[str] = (),
    outputs: Sequence[str] = (),
    openings: Sequence[str] = (),
    t: float = 0.0,
    params: Mapping[str, Any] | None = None,
    input_values: Mapping[str, Any] | None = None,
    method: str = "exact",
    eps: float = 1e-6,
    name: str | None = None,
) -> control.StateSpace:
    """Linearise at an operating point and return ``control.StateSpace``.

    Args:
        x: the operating point: a state (full vector or per block ``{"plant": [...]}``), an
            :class:`~blocksim.analysis.trim.OperatingPoint` (its state, time, parameters and
            input values are used), or ``None`` for the initial state.
        inputs: analysis-point inputs: exposed inputs, signals (``"sat.y"``: a perturbation
            added after the block, seen by every reader) or block input ports
            (``"plant.u"``, ``"plant.u[1]"``: that block only).
        outputs: signals measured (``"plant.y"``, ``"plant.x[4]"``), as the block computed
            them (before a perturbation or an opening at the same point).
        openings: loop openings: signals cut for every reader, or block input ports cut for
            that block; every other wire stays closed.
        params: parameter values ``{"block.param": v}`` at the operating point.
        input_values: values of exposed inputs at the operating point.
        method: ``"exact"`` (the chain rule with each block's Jacobian, differences for the
            blocks without one) or ``"differences"`` (the whole diagram, numerically).
        eps: relative step of the central differences.

    The returned system has an attribute ``jacobian_sources``: the blocks differentiated by
    their own Jacobian (``"exact"``) and numerically (``"finite_differences"``). States keep
    the diagram's names; in input and output names the '.' is written '_' (``"plant_y"``), as
    python-control does not allow dots there.
    """
    import control

    model = model_of(system)
    if model.plan.rates:  # sample times: blocksim.analysis.discrete (or a clear refusal)
        from blocksim.analysis.discrete import discrete_linearize

        if openings:
            raise DiagramError("linearize: loop openings are not supported for a discrete "
                               "diagram")
        return discrete_linearize(model, x, inputs=inputs, outputs=outputs, t=t,
                                  params=params, input_values=input_values, eps=eps,
                                  name=name)
    where = operating(model, x, t, params, input_values)
    A, B, C, D, pts, sources = linear_matrices(model, where, inputs, outputs, openings,
                                               method=method, eps=eps)
    # control.StateSpace (not control.ss, which loses the shape of an empty B or D) so that
    # a diagram linearised with no inputs (or no outputs) still gives a system: its A.
    try:
        sys_ = control.StateSpace(A, B, C, D, states=list(model.state_names),
                                  inputs=control_labels(pts.input_names, "input"),
                                  outputs=control_labels(list(pts.output_names), "output"),
                                  name=name or model.name)
    except control.ControlDimension as e:
        # python-control 0.10 turns an empty (1, 0) matrix into (0, 0): a one-state system
        # without inputs or outputs cannot be represented there.
        raise DiagramError(
            f"linearize: python-control cannot represent this {model.n_states}-state system "
            f"with {B.shape[1]} inputs and {C.shape[0]} outputs ({e}); name at least one input "
            "and one output") from None
    sys_.jacobian_sources = sources
    return sys_


def control_labels(names: Sequence[str], kind: str) -> list[str]:
    """Input/output names as python-control accepts them: ``"plant.y[1]"`` -> ``"plant_y[1]"``.

    python-control refuses a '.' in input and output names (there it means
    ``subsystem.signal``), so the block/port separator becomes its own delimiter ``_``. State
    names may keep their dots.
    """
    labels = [n.replace(".", "_") for n in names]
    if len(set(labels)) < len(labels):
        dup = sorted({a for a in labels if labels.count(a) > 1})
        raise DiagramError(f"linearize: {kind} names {dup} coincide once '.' is written '_' "
                           "(python-control does not allow '.' in signal names); rename a block")
    return labels


__all__ = ["METHODS", "IOMap", "Operating", "control_labels", "linear_matrices", "linearize",
           "model_of", "operating", "output_index", "parameter_vector", "resolve_inputs"]
