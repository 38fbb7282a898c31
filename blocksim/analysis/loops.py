"""Loop transfer, sensitivity and complementary sensitivity at an analysis point.

The sign convention is Simulink's ``getLoopTransfer``: at a point ``p`` (a signal, or a
whole vector signal for a MIMO loop), cut the wire, inject ``d`` after the cut and measure
the block's value ``y`` before it. With the loop broken there, ``y = -L d``: ``L`` is the
loop transfer such that the closed loop is ``u = -L u``. A negative-feedback loop of a plant
``G`` and a controller ``K`` has ``L = K G`` (or ``G K``, depending on the point), the
textbook return ratio, with no sign to add by hand. With the loop closed,

* ``S = (I + L)^-1`` maps a disturbance added at ``p`` to the signal its readers see;
* ``T = L (I + L)^-1 = I - S`` maps it to minus the block's own value at ``p``.

Other loops stay closed unless named in ``openings``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.analysis.linearize import (
    control_labels,
    linear_matrices,
    model_of,
    operating,
)
from blocksim.analysis.points import SIGNAL, resolve_place
from blocksim.compile import CompiledModel
from blocksim.errors import DiagramError
from blocksim.model.diagram import Diagram

if TYPE_CHECKING:
    import control


def _point_map(system: Diagram | CompiledModel, point: str, op: Any, openings: Sequence[str],
               t: float, params: Mapping[str, Any] | None,
               input_values: Mapping[str, Any] | None, method: str, cut: bool,
               kind: str) -> control.StateSpace:
    import control

    model = model_of(system)
    if resolve_place(model, point, "analysis point").kind != SIGNAL:
        raise DiagramError(f"{kind}: the point {point!r} is a block input port; name the "
                           "signal that drives it (a block output port)")
    where = operating(model, op, t, params, input_values)
    opens = [point, *openings] if cut else list(openings)
    A, B, C, D, pts, sources = linear_matrices(model, where, [point], [point], opens,
                                               method=method)
    labels = control_labels(pts.input_names, "input")
    sys_ = control.StateSpace(A, B, C, D, states=list(model.state_names), inputs=labels,
                              outputs=labels, name=point.replace(".", "_"))
    sys_.jacobian_sources = sources
    return sys_


def _label(point: str) -> str:
    return point.replace(".", "_")


def _with(sys_: control.StateSpace, sign: float, add_identity: bool,
          name: str) -> control.StateSpace:
    import control

    m = sys_.ninputs
    D = sign * np.asarray(sys_.D) + (np.eye(m) if add_identity else 0.0)
    out = control.StateSpace(sys_.A, sys_.B, sign * np.asarray(sys_.C), D,
                             states=sys_.state_labels, inputs=sys_.input_labels,
                             outputs=sys_.output_labels, name=name)
    out.jacobian_sources = sys_.jacobian_sources
    return out


def loop_transfer(system: Diagram | CompiledModel, point: str, op: Any = None, *,
                  openings: Sequence[str] = (), t: float = 0.0,
                  params: Mapping[str, Any] | None = None,
                  input_values: Mapping[str, Any] | None = None,
                  method: str = "exact") -> control.StateSpace:
    """The loop transfer ``L`` at ``point``, as ``control.StateSpace``.

    Convention (Simulink's): the loop is broken at ``point`` and ``L`` is the map such that
    the loop reads ``u = -L u``: inject ``d`` after the cut, the block's value before the cut
    is ``-L d``. For a unity negative-feedback loop ``K G`` at the actuator ``L = K G``, and
    ``control.stability_margins(L)`` gives the margins. A vector signal gives the MIMO loop
    (``m x m``); an element (``"u[1]"``) one loop of it, with the other elements closed.

    Args:
        point: a signal (``"sat.y"``, ``"ctrl.u[0]"``) or an exposed input.
        op: the operating point, as for :func:`~blocksim.analysis.linearize.linearize`.
        openings: further loops opened (signals or block input ports); all others closed.
        t, params, input_values, method: as for
            :func:`~blocksim.analysis.linearize.linearize`.
    """
    G = _point_map(system, point, op, openings, t, params, input_values, method, True,
                   "loop_transfer")
    return _with(G, -1.0, False, f"L_{_label(point)}")


def sensitivity(system: Diagram | CompiledModel, point: str, op: Any = None, *,
                openings: Sequence[str] = (), t: float = 0.0,
                params: Mapping[str, Any] | None = None,
                input_values: Mapping[str, Any] | None = None,
                method: str = "exact") -> control.StateSpace:
    """``S = (I + L)^-1`` at ``point`` with the loop closed: from a disturbance added at
    ``point`` to the signal its readers see (see :func:`loop_transfer` for the sign)."""
    G = _point_map(system, point, op, openings, t, params, input_values, method, False,
                   "sensitivity")
    return _with(G, 1.0, True, f"S_{_label(point)}")


def complementary_sensitivity(system: Diagram | CompiledModel, point: str, op: Any = None, *,
                              openings: Sequence[str] = (), t: float = 0.0,
                              params: Mapping[str, Any] | None = None,
                              input_values: Mapping[str, Any] | None = None,
                              method: str = "exact") -> control.StateSpace:
    """``T = L (I + L)^-1 = I - S`` at ``point`` with the loop closed: from a disturbance
    added at ``point`` to minus the block's own value there."""
    G = _point_map(system, point, op, openings, t, params, input_values, method, False,
                   "complementary_sensitivity")
    return _with(G, -1.0, False, f"T_{_label(point)}")


__all__ = ["complementary_sensitivity", "loop_transfer", "sensitivity"]
