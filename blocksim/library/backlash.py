"""Backlash (play): the output holds inside a dead band and is driven by the input at its edges.

The mode is a continuous state with zero derivative, changed only by the reset maps of the
zero-crossing guards, so every engagement and disengagement instant is located by root
finding to the engine's event tolerance (see docs/hybrid.md) and the output is exact
between them on every path.
"""

from __future__ import annotations

import math

import numpy as np

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

#: ``p`` of a :class:`Backlash`: the dead band's full width.
BACKLASH_PARAMS = ParamLayout(width=1)
(P_BL_WIDTH,) = BACKLASH_PARAMS.offsets()
#: The modes of a :class:`Backlash` (its state ``mode``).
MODE_FREE, MODE_UP, MODE_DOWN = 0.0, 1.0, -1.0


class Backlash(Block):
    """The backlash (play) operator of dead-band width ``width``, starting at ``y0``.

    While the input moves inside the band ``[y - width/2, y + width/2]`` the output holds.
    Once the input reaches an edge and drives on, the output follows it shifted by half the
    width: ``y = u - width/2`` driven upward, ``y = u + width/2`` driven downward, until the
    input turns back (its rate ``du`` changes sign), where the output holds again.

    Ports: ``u`` (the input) and ``du`` (its time derivative, d u / d t) in, ``y`` out; ``y``
    reads ``u`` only. The turn of the input is a zero of its rate, not a level of the input,
    so the block takes the rate as an input to locate the disengagement exactly (wire the
    signal that the input integrates, or the derivative of a source).

    States ``[y_hold, mode]`` (zero derivatives): ``mode`` is 0 (free, ``y = y_hold``), +1
    (driven upward) or -1 (driven downward). Guards: ``engage_up`` (free, ``u - width/2 -
    y_hold`` rising), ``engage_down`` (free, ``u + width/2 - y_hold`` falling) and
    ``release`` (driven, the rate turning: ``du`` falling through 0 upward, ``-du``
    downward). The engage resets set the mode and ``y_hold`` to the driven output; the
    release sets ``y_hold`` to the output at that instant and frees the block. The start
    is free at ``y0``: the input at the start time should lie in ``[y0 - width/2, y0 +
    width/2]`` (an input outside it is not pulled back; it engages at its next crossing).
    """

    scalar_kernel = True
    param_layout = BACKLASH_PARAMS
    n_guards = 3
    guard_directions = (1, -1, -1)
    guard_names = ("engage_up", "engage_down", "release")
    terminal = (False, False, False)

    def __init__(self, width: float = 1.0, y0: float = 0.0, unit: str | None = None):
        width, y0 = float(width), float(y0)
        if not (math.isfinite(width) and width > 0.0):
            raise DiagramError(f"Backlash: width must be finite and positive, got {width!r}")
        if not math.isfinite(y0):
            raise DiagramError(f"Backlash: y0 must be finite, got {y0!r}")
        super().__init__(inputs={"u": Port(unit=unit), "du": Port()},
                         outputs={"y": Port(unit=unit, reads=("u",))}, n_states=2,
                         x0=[y0, MODE_FREE], state_names=["y_hold", "mode"],
                         params={"width": width})

    @staticmethod
    def outputs(t, x, u, p):
        if x[1] > 0.5:
            return (u[0] - 0.5 * p[P_BL_WIDTH],)
        if x[1] < -0.5:
            return (u[0] + 0.5 * p[P_BL_WIDTH],)
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (0.0, 0.0)

    @staticmethod
    def guards(t, x, u, p):
        half = 0.5 * p[P_BL_WIDTH]
        if x[1] > 0.5:
            return (-1.0, 1.0, u[1])
        if x[1] < -0.5:
            return (-1.0, 1.0, -u[1])
        return (u[0] - half - x[0], u[0] + half - x[0], 1.0)

    def reset(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
              k: int) -> np.ndarray:
        """Guard 0 drives upward, guard 1 downward, guard 2 frees the block at its output."""
        half = 0.5 * float(p[P_BL_WIDTH])
        if k == 0:
            return np.array([float(u[0]) - half, MODE_UP])
        if k == 1:
            return np.array([float(u[0]) + half, MODE_DOWN])
        y = self.outputs(t, x, u, p)[0]
        return np.array([float(y), MODE_FREE])

    def jacobian(self, t, x, u, p):
        """Free: ``y`` follows ``y_hold``; driven: ``y`` follows ``u`` (slope 1)."""
        driven = abs(float(x[1])) > 0.5
        return {"dy_dx": np.array([[0.0 if driven else 1.0, 0.0]]),
                "dy_du": np.array([[1.0 if driven else 0.0, 0.0]]),
                "dx_dx": np.zeros((2, 2)), "dx_du": np.zeros((2, 2))}
