"""Linearisation of sampled diagrams: a purely discrete, single-rate diagram as
``control.StateSpace(A, B, C, D, dt=period)``.

At a hit every block of the rate is due: its outputs ``y[k] = g(x[k], u[k])`` and updates
``x[k+1] = f(x[k], u[k])`` are those of one call of the interpreter's hit
(:func:`blocksim.backends.interpreter.hit`), differentiated here by central differences over
the discrete states (the held outputs are eliminated: every output is live at a hit) and the
exposed inputs. A diagram with continuous states, or with more than one rate, is refused with
the blocks of each rate named.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.backends.interpreter import hit
from blocksim.errors import DiagramError, suggest

if TYPE_CHECKING:
    import control

    from blocksim.compile import CompiledModel


def rate_blocks(model: CompiledModel) -> dict[str, list[str]]:
    """Each rate's description -> its blocks; continuous blocks with states under
    ``"continuous"`` (stateless continuous blocks are algebraic at a hit)."""
    lay = model.layout
    out: dict[str, list[str]] = {}
    for li, name in enumerate(lay.leaves):
        rate = lay.leaf_rate[li]
        if rate.is_discrete and not lay.leaf_method[li]:
            out.setdefault(rate.describe(), []).append(name)
        elif lay.blocks[li].n_states:
            key = "continuous" if not rate.is_discrete else (
                f"{rate.describe()}, sampled continuous")
            out.setdefault(key, []).append(name)
    return out


def check_single_rate(model: CompiledModel) -> float:
    """The period of a purely discrete single-rate model, or a :class:`DiagramError` naming
    the blocks of each rate."""
    rates = rate_blocks(model)
    discrete_only = [k for k in rates if k.startswith("discrete") and "sampled" not in k]
    if len(rates) == 1 and len(discrete_only) == 1 and len(model.plan.rates) == 1:
        return float(model.plan.rates[0].period)
    listing = "; ".join(f"{k}: {', '.join(v)}" for k, v in rates.items())
    raise DiagramError(f"linearize: '{model.name}' mixes rates (or continuous states with a "
                       f"sample time), which has no single linear model; the blocks by rate: "
                       f"{listing}. Linearise a purely discrete single-rate diagram, or a "
                       "continuous one")


def discrete_linearize(model: CompiledModel, x: Any = None, *, inputs: Sequence[str] = (),
                       outputs: Sequence[str] = (), t: float = 0.0,
                       params: Mapping[str, Any] | None = None,
                       input_values: Mapping[str, Any] | None = None, eps: float = 1e-6,
                       name: str | None = None) -> control.StateSpace:
    """``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` of a purely discrete,
    single-rate ``model`` at the discrete state ``x`` (full vector or per block; default
    the initial state), as ``control.StateSpace(..., dt=period)``.

    ``inputs``: exposed inputs of the diagram; ``outputs``: signals (``"block.port"``).
    The states are the blocks' discrete states (``model.state_names`` without the held
    outputs).
    """
    import control

    period = check_single_rate(model)
    lay = model.layout
    X0 = (np.asarray(x, dtype=float).reshape(-1).copy() if isinstance(x, np.ndarray)
          else model.initial_state(x))
    if X0.size != model.n_states:
        raise DiagramError(f"linearize: the state has {X0.size} elements, '{model.name}' has "
                           f"{model.n_states}")
    P0 = model.context(params, input_values).P
    states = np.flatnonzero(lay.discrete_mask & ~lay.held_mask)
    in_slices = []
    for nm in inputs:
        if nm not in model.inputs:
            raise DiagramError(f"linearize: {nm!r} is not an exposed input of '{model.name}' "
                               "(a discrete diagram is linearised at its exposed inputs)"
                               + suggest(nm, model.inputs))
        in_slices.append(model.param_slices[f"{nm}.value"][0])
    u_idx = np.concatenate([np.arange(s.start, s.stop) for s in in_slices]) if in_slices \
        else np.zeros(0, dtype=int)
    y_idx = (np.concatenate([model.signal(o).index for o in outputs]) if outputs
             else np.zeros(0, dtype=int))
    due = np.ones(1, dtype=np.int64)

    def step(xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = X0.copy()
        X[states] = xs
        P = P0.copy()
        P[u_idx] = us
        Y = hit(model.plan, t, X, P, due)
        return X[states].copy(), Y[y_idx].copy()

    xs0, us0 = X0[states], P0[u_idx]
    n, m = xs0.size, us0.size
    A, B = np.zeros((n, n)), np.zeros((n, m))
    C, D = np.zeros((y_idx.size, n)), np.zeros((y_idx.size, m))
    for j in range(n + m):
        v = xs0[j] if j < n else us0[j - n]
        h = eps * max(1.0, abs(v))
        dx, du = np.zeros(n), np.zeros(m)
        if j < n:
            dx[j] = h
        else:
            du[j - n] = h
        fp, yp = step(xs0 + dx, us0 + du)
        fm, ym = step(xs0 - dx, us0 - du)
        (A if j < n else B)[:, j if j < n else j - n] = (fp - fm) / (2 * h)
        (C if j < n else D)[:, j if j < n else j - n] = (yp - ym) / (2 * h)
    names = [model.state_names[i] for i in states]
    return control.StateSpace(A, B, C, D, dt=period, states=names,
                              inputs=[nm.replace(".", "_") for nm in inputs],
                              outputs=[o.replace(".", "_") for o in outputs],
                              name=name or model.name)


__all__ = ["check_single_rate", "discrete_linearize", "rate_blocks"]
