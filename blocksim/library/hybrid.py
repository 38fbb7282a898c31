"""Blocks whose output switches at zero-crossing events: the relay and the threshold switch.

Each keeps its mode as a continuous state with zero derivative, changed only by the reset
map of a guard, so the solver never integrates across a switch: the switching time is found
by root finding to the engine's event tolerance (see docs/hybrid.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.discrete import port_shape
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

#: ``p`` of a :class:`Relay`: the switch-on and switch-off points, the two output values.
RELAY_PARAMS = ParamLayout(on_point=1, off_point=1, on_value=1, off_value=1)
P_RELAY_ON_POINT, P_RELAY_OFF_POINT, P_RELAY_ON_VALUE, P_RELAY_OFF_VALUE = (
    RELAY_PARAMS.offsets())
#: ``p`` of a :class:`Switch`: the threshold on ``u2``.
SWITCH_PARAMS = ParamLayout(threshold=1)
(P_SWITCH_THRESHOLD,) = SWITCH_PARAMS.offsets()


class Relay(Block):
    """A relay with hysteresis: ``y = on_value`` once ``u`` has risen through ``on_point``,
    ``off_value`` once it has fallen through ``off_point`` (``off_point <= on_point``).

    State: the mode (1 on, 0 off; starts at ``initially_on``), changed by the guards ``on``
    (``u - on_point`` rising) and ``off`` (``u - off_point`` falling). Between the two points
    the relay keeps its mode. Ports: ``u`` in, ``y`` out; ``y`` depends on the mode only, so
    it does not read ``u`` (a relay never closes an algebraic loop).
    """

    scalar_kernel = True
    param_layout = RELAY_PARAMS
    n_guards = 2
    guard_directions = (1, -1)
    guard_names = ("on", "off")
    terminal = (False, False)

    def __init__(self, on_point: float = 0.5, off_point: float = -0.5, on_value: float = 1.0,
                 off_value: float = 0.0, initially_on: bool = False,
                 unit_in: str | None = None, unit_out: str | None = None):
        if not off_point <= on_point:
            raise DiagramError(f"Relay: off_point {off_point} must not exceed on_point "
                               f"{on_point}")
        super().__init__(inputs={"u": Port(unit=unit_in)},
                         outputs={"y": Port(unit=unit_out, reads=())}, n_states=1,
                         x0=[1.0 if initially_on else 0.0], state_names=["mode"],
                         params={"on_point": on_point, "off_point": off_point,
                                 "on_value": on_value, "off_value": off_value})

    @staticmethod
    def outputs(t, x, u, p):
        if x[0] > 0.5:
            return (p[P_RELAY_ON_VALUE],)
        return (p[P_RELAY_OFF_VALUE],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (0.0,)

    @staticmethod
    def guards(t, x, u, p):
        return (u[0] - p[P_RELAY_ON_POINT], u[0] - p[P_RELAY_OFF_POINT])

    def reset(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
              k: int) -> np.ndarray:
        """Guard 0 (``on``) switches on, guard 1 (``off``) switches off."""
        return np.array([1.0 if k == 0 else 0.0])


class Switch(Block):
    """``y = u1`` while ``u2 >= threshold``, else ``u3``, switching at located events.

    State: the mode (1 passes ``u1``, 0 passes ``u3``; starts from ``initial``, ``"u1"`` or
    ``"u3"``), set by the guards ``rising`` and ``falling`` of ``u2 - threshold``. Ports:
    ``u1``, ``u2`` (scalar control), ``u3`` in (``u1``, ``u3`` and ``y`` of ``shape``); ``y``
    reads ``u1`` and ``u3``, not ``u2``.
    """

    scalar_kernel = True
    param_layout = SWITCH_PARAMS
    n_guards = 2
    guard_directions = (1, -1)
    guard_names = ("rising", "falling")
    terminal = (False, False)

    def __init__(self, threshold: float = 0.0, initial: str = "u1", shape: Any = None,
                 unit: str | None = None):
        if initial not in ("u1", "u3"):
            raise DiagramError(f"Switch: initial must be 'u1' or 'u3', got {initial!r}")
        shp = port_shape(shape)
        super().__init__(inputs={"u1": Port(shp, unit=unit), "u2": Port(),
                                 "u3": Port(shp, unit=unit)},
                         outputs={"y": Port(shp, unit=unit, reads=("u1", "u3"))}, n_states=1,
                         x0=[1.0 if initial == "u1" else 0.0], state_names=["mode"],
                         params={"threshold": threshold})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = len(y)
        if x[0] > 0.5:
            for i in range(n):
                y[i] = u[i]
        else:
            for i in range(n):
                y[i] = u[n + 1 + i]

    @staticmethod
    def derivatives(t, x, u, p):
        return (0.0,)

    @staticmethod
    def guards(t, x, u, p):
        g = u[len(u) >> 1] - p[P_SWITCH_THRESHOLD]
        return (g, g)

    def reset(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
              k: int) -> np.ndarray:
        """Guard 0 (``rising``) selects ``u1``, guard 1 (``falling``) selects ``u3``."""
        return np.array([1.0 if k == 0 else 0.0])
