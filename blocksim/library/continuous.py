"""Continuous-time blocks: the integrator, and its limited / resettable form (events)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

#: ``p`` of a :class:`LimitedIntegrator`: the bounds, the reset threshold and the reset value
#: used when the block has no ``reset_value`` input (its ``x0``).
LIMITED_PARAMS = ParamLayout(lower=1, upper=1, threshold=1, x0=1)
P_LI_LOWER, P_LI_UPPER, P_LI_THRESHOLD, P_LI_X0 = LIMITED_PARAMS.offsets()
#: ``reset=`` of an :class:`Integrator`: the direction of its reset guard.
RESET_DIRECTIONS = {"rising": 1, "falling": -1, "either": 0}


def uses_events(lower: float, upper: float, reset: str) -> bool:
    """Whether an :class:`Integrator` with these arguments needs limits or a reset."""
    return reset != "none" or math.isfinite(float(lower)) or math.isfinite(float(upper))


def bound_mode(x: float, lower: float, upper: float) -> float:
    """The mode of a :class:`LimitedIntegrator` whose state is ``x``: +1.0 at the upper
    bound, -1.0 at the lower one, 0.0 inside."""
    return 1.0 if x >= upper else (-1.0 if x <= lower else 0.0)


class Integrator(Block):
    """``x' = u``, ``y = x``, starting from ``x0``; optionally limited and resettable.

    Ports: ``u`` in, ``y`` out (``y`` does not read ``u``), of the shape of ``x0`` (or
    ``shape``). Without ``lower``/``upper``/``reset`` this is the plain integrator (any
    shape, no events). With any of them the block is a ``LimitedIntegrator`` (scalar;
    see there): ``lower``/``upper`` bound the state (held at a bound while ``u`` pushes
    outward), ``reset`` (``"rising"``, ``"falling"`` or ``"either"``) adds an input ``reset``
    whose crossing of ``reset_threshold`` in that direction resets the state to ``x0``, or to
    the input ``reset_value`` when ``reset_value_input`` is true.
    """

    scalar_kernel = True
    #: jacobian() is the same at every (t, x, u): the implicit solvers' Jacobian takes it
    #: once (blocksim.analysis.coupling; honoured on the class that defines jacobian())
    constant_jacobian = True

    def __new__(cls, *args: Any, **kwargs: Any) -> Integrator:
        # Limits and resets are keyword-only: they pick the event-based form.
        if cls is Integrator and uses_events(kwargs.get("lower", -math.inf),
                                             kwargs.get("upper", math.inf),
                                             kwargs.get("reset", "none")):
            cls = LimitedIntegrator
        return super().__new__(cls, *args, **kwargs)

    def __init__(self, x0: Any = 0.0, shape: Any = None, unit: str | None = None, *,
                 lower: float = -math.inf, upper: float = math.inf, reset: str = "none",
                 reset_threshold: float = 0.0, reset_value_input: bool = False):
        v = np.asarray(x0, dtype=float)
        shp = v.shape if shape is None else ((shape,) if isinstance(shape, int) else tuple(shape))
        v = np.broadcast_to(v, shp)
        super().__init__(inputs={"u": Port(shp)}, outputs={"y": Port(shp, unit=unit, reads=())},
                         n_states=int(np.prod(shp, dtype=int)), x0=v.reshape(-1))

    @staticmethod
    def outputs(t, x, u, p):
        return x

    @staticmethod
    def derivatives(t, x, u, p):
        return u

    def jacobian(self, t, x, u, p):
        n = x.size
        return {"dy_dx": np.eye(n), "dy_du": np.zeros((n, n)), "dx_dx": np.zeros((n, n)),
                "dx_du": np.eye(n)}


class LimitedIntegrator(Integrator):
    """The scalar ``Integrator`` with bounds and a reset, through zero-crossing events.

    States ``[x, mode]``: ``mode`` is 0 (free), +1 (at ``upper``) or -1 (at ``lower``),
    constant between events. Free, ``x' = u``; at the upper bound ``x' = min(u, 0)`` (held
    while ``u`` pushes outward, leaving as soon as it turns inward), at the lower bound
    ``x' = max(u, 0)``. Guards (only those the instance uses, in this order): ``reset`` (the
    ``reset`` input minus ``reset_threshold``, in the declared direction), ``upper``
    (``x - upper`` rising), ``lower`` (``x - lower`` falling) and ``release`` (at a bound, the
    input turning inward: ``u`` falling through 0 at the upper bound, ``-u`` at the lower
    one). Reset maps: ``upper``/``lower`` set ``x`` to the bound (exactly) and its mode,
    ``release`` frees it, ``reset`` sets ``x`` to ``x0`` or to the ``reset_value`` input
    (clipped to the bounds; the mode of the bound it lands on). An ``x0`` at a bound starts
    in that bound's mode. Ports: ``u``, then ``reset`` and ``reset_value`` when used;
    ``y = x``. ``Integrator(...)`` with limits or a reset builds this block.
    """

    scalar_kernel = True
    param_layout = LIMITED_PARAMS

    def __init__(self, x0: Any = 0.0, shape: Any = None, unit: str | None = None, *,
                 lower: float = -math.inf, upper: float = math.inf, reset: str = "none",
                 reset_threshold: float = 0.0, reset_value_input: bool = False):
        v = np.asarray(x0, dtype=float)
        if v.size != 1 or shape not in (None, (), 1, (1,)):
            raise DiagramError("Integrator: limits and reset need a scalar integrator, got "
                               f"x0 of shape {v.shape} and shape {shape!r}")
        x0f = float(v.reshape(-1)[0])
        lower, upper = float(lower), float(upper)
        if not lower < upper:
            raise DiagramError(f"Integrator: lower {lower} must be below upper {upper}")
        if not lower <= x0f <= upper:
            raise DiagramError(f"Integrator: x0 {x0f} lies outside [{lower}, {upper}]")
        if reset != "none" and reset not in RESET_DIRECTIONS:
            raise DiagramError(f"Integrator: reset must be 'none', 'rising', 'falling' or "
                               f"'either', got {reset!r}")
        if reset_value_input and reset == "none":
            raise DiagramError("Integrator: reset_value_input needs a reset ('rising', "
                               "'falling' or 'either')")
        ins = {"u": Port()}
        names: list[str] = []
        dirs: list[int] = []
        if reset != "none":
            ins["reset"] = Port()
            if reset_value_input:
                ins["reset_value"] = Port()
            names.append("reset")
            dirs.append(RESET_DIRECTIONS[reset])
        self.limited = math.isfinite(lower) or math.isfinite(upper)
        if self.limited:
            names += ["upper", "lower", "release"]
            dirs += [1, -1, -1]
        self.n_guards = len(names)
        self.guard_names = tuple(names)
        self.guard_directions = tuple(dirs)
        self.terminal = (False,) * len(names)
        Block.__init__(self, inputs=ins, outputs={"y": Port(unit=unit, reads=())}, n_states=2,
                       x0=[x0f, bound_mode(x0f, lower, upper)], state_names=["x", "mode"],
                       params={"lower": lower, "upper": upper, "threshold": reset_threshold,
                               "x0": x0f})

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        mode = x[1]
        if mode > 0.0 and x[0] >= p[P_LI_UPPER]:
            return (min(u[0], 0.0), 0.0)
        if mode < 0.0 and x[0] <= p[P_LI_LOWER]:
            return (max(u[0], 0.0), 0.0)
        return (u[0], 0.0)

    @staticmethod
    def guards_into(t, x, u, p, g):
        k = 0
        if len(u) > 1:
            g[0] = u[1] - p[P_LI_THRESHOLD]
            k = 1
        if len(g) > k:
            mode = x[1]
            g[k] = x[0] - p[P_LI_UPPER]
            g[k + 1] = x[0] - p[P_LI_LOWER]
            if mode > 0.0:
                g[k + 2] = u[0]
            elif mode < 0.0:
                g[k + 2] = -u[0]
            else:
                g[k + 2] = 1.0

    def reset(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
              k: int) -> np.ndarray:
        """The state after guard ``k`` (see the class docstring)."""
        lower, upper = float(p[P_LI_LOWER]), float(p[P_LI_UPPER])
        name = self.guard_names[k]
        if name == "upper":
            return np.array([upper, 1.0])
        if name == "lower":
            return np.array([lower, -1.0])
        if name == "release":
            return np.array([float(x[0]), 0.0])
        value = float(u[2]) if len(u) > 2 else float(p[P_LI_X0])
        value = min(max(value, lower), upper)
        return np.array([value, bound_mode(value, lower, upper)])

    def jacobian(self, t, x, u, p):
        return None
