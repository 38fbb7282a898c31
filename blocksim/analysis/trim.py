"""Operating-point (trim) search, in the spirit of python-control's ``find_operating_point``.

Unknowns are the free states and free inputs; equations are the chosen state derivatives at
their targets (zero by default: an equilibrium; ``dx0`` for a steady turn or climb) and the
output targets. Solved with ``scipy.optimize.least_squares`` on the diagram's Jacobian
(:mod:`blocksim.analysis.jacobian`). The answer is a success only when the largest residual
is below ``residual_tol``: a solver that stops on a flat gradient at a point that solves
nothing reports ``success=False``, the residual and its worst rows.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from blocksim.analysis.jacobian import DiagramJacobian
from blocksim.analysis.linearize import model_of, parameter_vector
from blocksim.analysis.points import evaluate_points, resolve_points
from blocksim.compile import CompiledModel
from blocksim.errors import DiagramError, suggest
from blocksim.model.diagram import Diagram

#: Default largest residual accepted as a solution.
RESIDUAL_TOL = 1e-8


@dataclass
class OperatingPoint:
    """A solved operating point: state, input, outputs, derivatives and the residual.

    Attributes:
        x, u, y, dx: the state, the values at the inputs, the outputs, the derivatives.
        residual: the largest absolute residual; ``success``: ``residual <= tol``.
        worst: the largest residual rows, ``(row name, value)``, largest first.
        inputs: the input names as given (``u`` is their value); ``t``, ``params``: where it
            was found (:func:`~blocksim.analysis.linearize.linearize` takes the whole point).
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    dx: np.ndarray
    residual: float
    success: bool
    message: str = ""
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)
    state_names: list[str] = field(default_factory=list)
    worst: list[tuple[str, float]] = field(default_factory=list)
    inputs: list[str] = field(default_factory=list)
    t: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    tol: float = RESIDUAL_TOL

    def __str__(self) -> str:
        rows = [f"operating point ({'converged' if self.success else 'NOT converged'}, "
                f"residual {self.residual:.3g}, tolerance {self.tol:.3g})"]
        rows += [f"  {n} = {v:.10g}" for n, v in zip(self.state_names, self.x, strict=True)]
        rows += [f"  {n} = {v:.10g}" for n, v in zip(self.input_names, self.u, strict=True)]
        if not self.success:
            rows.append("  largest residuals: " + ", ".join(f"{n} = {v:.3g}"
                                                            for n, v in self.worst))
        return "\n".join(rows)


def _state_indices(model: CompiledModel, items: Sequence[int | str]) -> list[int]:
    out = []
    for it in items:
        if isinstance(it, (int, np.integer)):
            if not 0 <= int(it) < model.n_states:
                raise DiagramError(f"trim: state index {it} out of range (0..{model.n_states - 1})")
            out.append(int(it))
        elif it in model.state_names:
            out.append(model.state_names.index(it))
        elif it in model.state_slices:
            sl = model.state_slices[it]
            out.extend(range(sl.start, sl.stop))
        else:
            raise DiagramError(f"trim: unknown state {it!r}" + suggest(str(it),
                                                                       model.state_names))
    return out


def _vector(v: Any, n: int, what: str, default: float = 0.0) -> np.ndarray:
    a = np.full(n, default) if v is None else np.asarray(v, dtype=float).reshape(-1)
    if a.size != n:
        raise DiagramError(f"trim: {what} has {a.size} elements, expected {n}")
    return a


def find_operating_point(
    system: Diagram | CompiledModel,
    x0: Mapping[str, Sequence[float]] | np.ndarray | None = None,
    u0: Sequence[float] | None = None,
    *,
    inputs: Sequence[str] = (),
    outputs: Sequence[str] = (),
    y0: Sequence[float] | None = None,
    fixed_states: Sequence[int | str] = (),
    fixed_inputs: Sequence[int] = (),
    derivatives: Sequence[int | str] | None = None,
    dx0: Sequence[float] | None = None,
    t: float = 0.0,
    params: Mapping[str, Any] | None = None,
    tol: float = 1e-12,
    residual_tol: float = RESIDUAL_TOL,
) -> OperatingPoint:
    """Find ``x, u`` with the chosen derivatives at ``dx0`` (zero) and outputs at ``y0``.

    Args:
        x0, u0: initial guesses (and the values of fixed states/inputs).
        inputs: analysis-point inputs as in :func:`~blocksim.analysis.linearize.linearize`;
            ``u`` is the value added there (for an exposed input: its value).
        outputs, y0: outputs constrained to the targets ``y0``.
        fixed_states: states held at ``x0`` (indices, state names or block names).
        fixed_inputs: indices into ``u`` held at ``u0``.
        derivatives: which derivatives are constrained (default: all).
        dx0: their targets, one per constrained derivative (default zero).
        params: parameter values ``{"block.param": v}`` of the search.
        tol: the solver's tolerances (``xtol``, ``ftol``, ``gtol``).
        residual_tol: largest absolute residual accepted as a solution.
    """
    from scipy.optimize import least_squares

    model = model_of(system)
    P = parameter_vector(model, params)
    x_init = (np.asarray(x0, dtype=float).reshape(-1).copy() if isinstance(x0, np.ndarray)
              else model.initial_state(x0))
    pts = resolve_points(model, inputs, outputs)
    m = pts.n_inputs
    u_init = _vector(u0, m, "u0")
    y_target = _vector(y0, pts.outputs.size, "y0")
    fx = set(_state_indices(model, fixed_states))
    free_x = [i for i in range(model.n_states) if i not in fx]
    bad = [i for i in fixed_inputs if not 0 <= int(i) < m]
    if bad:
        raise DiagramError(f"trim: fixed_inputs {bad} out of range ({m} inputs)")
    free_u = [i for i in range(m) if i not in set(fixed_inputs)]
    didx = (list(range(model.n_states)) if derivatives is None
            else _state_indices(model, derivatives))
    dx_target = _vector(dx0, len(didx), "dx0")
    rows = ([f"d/dt {model.state_names[i]}" for i in didx]
            + [f"{n} - y0" for n in pts.output_names])
    dj = DiagramJacobian(model.plan, pts)
    n = model.n_states
    cols = free_x + [n + j for j in free_u]

    def unpack(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = x_init.copy()
        u = u_init.copy()
        x[free_x] = z[:len(free_x)]
        u[free_u] = z[len(free_x):]
        return x, u

    def residual(z: np.ndarray) -> np.ndarray:
        x, u = unpack(z)
        Ysrc, _, dX = evaluate_points(model.plan, t, x, P, pts, u)
        return np.concatenate([dX[didx] - dx_target, Ysrc[pts.outputs] - y_target])

    def jac(z: np.ndarray) -> np.ndarray:
        x, u = unpack(z)
        JYs, JdX = dj(t, x, P, u)
        return np.vstack([JdX[didx][:, cols], JYs[pts.outputs][:, cols]])

    z0 = np.concatenate([x_init[free_x], u_init[free_u]])
    if z0.size == 0:
        raise DiagramError("trim: nothing is free (all states and inputs fixed)")
    r0 = residual(z0)
    if r0.size == 0:
        raise DiagramError("trim: nothing to solve (no derivative and no output constrained)")
    scale = np.maximum(1.0, np.abs(z0))
    sol = least_squares(residual, z0, jac=jac, x_scale=scale, xtol=tol, ftol=tol, gtol=tol,
                        method="lm" if r0.size >= z0.size else "trf", max_nfev=10000)
    x, u = unpack(sol.x)
    Ysrc, _, dX = evaluate_points(model.plan, t, x, P, pts, u)
    r = residual(sol.x)
    res = float(np.max(np.abs(r)))
    order = np.argsort(-np.abs(r))[:3]
    ok = bool(np.isfinite(res) and res <= residual_tol)
    msg = str(sol.message)
    if not ok:
        msg = (f"no operating point: the largest residual {res:.3g} exceeds the tolerance "
               f"{residual_tol:.3g} (solver: {sol.message})")
    return OperatingPoint(x, u, Ysrc[pts.outputs], dX, res, ok, msg, pts.input_names,
                          list(pts.output_names), list(model.state_names),
                          [(rows[i], float(r[i])) for i in order], list(inputs), float(t),
                          dict(params or {}), residual_tol)


__all__ = ["RESIDUAL_TOL", "OperatingPoint", "find_operating_point"]
