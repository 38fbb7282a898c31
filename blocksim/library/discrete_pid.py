"""The discrete PID controller: filtered derivative, output limits and anti-windup."""

from __future__ import annotations

import math

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

#: ``p`` of a :class:`DiscretePID`: the gains, the filter coefficient, the period, the output
#: limits, the back-calculation gain and the anti-windup scheme (:data:`ANTI_WINDUP`).
PID_PARAMS = ParamLayout(kp=1, ki=1, kd=1, N=1, Ts=1, lower=1, upper=1, kb=1, scheme=1)
(P_PID_KP, P_PID_KI, P_PID_KD, P_PID_N, P_PID_TS, P_PID_LOWER, P_PID_UPPER, P_PID_KB,
 P_PID_SCHEME) = PID_PARAMS.offsets()
#: The anti-windup schemes, by the value of the ``scheme`` parameter.
ANTI_WINDUP = {"none": 0.0, "clamping": 1.0, "back_calculation": 2.0}


class DiscretePID(Block):
    """PID on the error ``u``, parallel form, forward Euler, at the period ``Ts``.

    With the integrator state ``I`` and the derivative filter state ``f`` (the state vector
    ``[I, f]``), at each hit::

        d[k] = N (kd u[k] - f[k])                 (derivative through N / (1 + N Ts/(z - 1)))
        v[k] = kp u[k] + I[k] + d[k]              (unlimited output)
        y[k] = clip(v[k], lower, upper)
        f[k+1] = f[k] + Ts d[k]
        I[k+1] = I[k] + Ts ki u[k]                         (anti_windup = "none")
        I[k+1] = I[k] + Ts (ki u[k] + kb (y[k] - v[k]))    ("back_calculation")
        I[k+1] = I[k] + Ts ki u[k], or I[k] while the output is limited and the
                 increment would push it further into the limit   ("clamping", default)

    ``N Ts`` must lie in (0, 2) when ``kd`` is not zero (a stable filter). Ports: ``u`` (the
    error) in, ``y`` out (it reads ``u`` unless ``kp = kd = 0``). ``I0`` is the initial
    integrator state.
    """

    #: the period is also a kernel weight: structural, not settable at run time
    rate_params = ("Ts",)

    scalar_kernel = True
    param_layout = PID_PARAMS

    def __init__(self, Ts: float, kp: float = 1.0, ki: float = 0.0, kd: float = 0.0,
                 N: float = 100.0, lower: float = -math.inf, upper: float = math.inf,
                 anti_windup: str = "clamping", kb: float = 1.0, I0: float = 0.0,
                 offset: float = 0.0, unit_in: str | None = None,
                 unit_out: str | None = None):
        if anti_windup not in ANTI_WINDUP:
            raise DiagramError(f"DiscretePID: anti_windup must be one of "
                               f"{', '.join(ANTI_WINDUP)}, got {anti_windup!r}")
        if not lower <= upper:
            raise DiagramError(f"DiscretePID: lower {lower} exceeds upper {upper}")
        self.sample_time = discrete(Ts, offset)
        if kd != 0.0 and not 0.0 < N * Ts < 2.0:
            raise DiagramError(f"DiscretePID: the derivative filter needs 0 < N Ts < 2 to be "
                               f"stable, got N = {N}, Ts = {Ts} (N Ts = {N * Ts:g})")
        if not lower <= I0 <= upper:
            raise DiagramError(f"DiscretePID: I0 {I0} lies outside [{lower}, {upper}]")
        reads = ("u",) if (kp != 0.0 or kd != 0.0) else ()
        super().__init__(inputs={"u": Port(unit=unit_in)},
                         outputs={"y": Port(unit=unit_out, reads=reads)}, n_states=2,
                         x0=[I0, 0.0], state_names=["I", "f"],
                         params={"kp": kp, "ki": ki, "kd": kd, "N": N, "Ts": Ts,
                                 "lower": lower, "upper": upper, "kb": kb,
                                 "scheme": ANTI_WINDUP[anti_windup]})

    @staticmethod
    def outputs(t, x, u, p):
        e = u[0]
        v = p[P_PID_KP] * e + x[0] + p[P_PID_N] * (p[P_PID_KD] * e - x[1])
        return (min(max(v, p[P_PID_LOWER]), p[P_PID_UPPER]),)

    @staticmethod
    def update(t, x, u, p):
        e = u[0]
        ts = p[P_PID_TS]
        d = p[P_PID_N] * (p[P_PID_KD] * e - x[1])
        v = p[P_PID_KP] * e + x[0] + d
        y = min(max(v, p[P_PID_LOWER]), p[P_PID_UPPER])
        inc = ts * p[P_PID_KI] * e
        scheme = p[P_PID_SCHEME]
        if scheme > 1.5:
            inc += ts * p[P_PID_KB] * (y - v)
        elif scheme > 0.5 and inc * (v - y) > 0.0:
            inc = 0.0
        return (x[0] + inc, x[1] + ts * d)
