"""Blocks around the AHV model: the plant, the channel linearisation, the disturbance truth.

All three call the generated kernels of :mod:`ahv_blocks._model_generated` (through the
``*_1d`` names of :mod:`ahv_blocks.model`), so the equations exist once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blocksim import Block, Port

from . import _plain_kernels as K
from . import model as M
from .batch_forms import (
    channel_linearization,
    lumped_disturbance,
    plant_outputs,
    plant_state_outputs,
    plant_xdot,
)
from .layouts import (
    LUMPED_INPUTS,
    LUMPED_U_U,
    LUMPED_U_X,
    LUMPED_U_XDOT,
    MODE_ADDITIVE,
    MODE_CHANNEL,
    MODE_NONE,
    N_P,
    N_UNC,
    NOMINAL_PARAMS,
    P_MODE,
    P_P0,
    P_UNCERTAIN,
    PLANT_INPUTS,
    PLANT_PARAMS,
    U_D,
    U_DELTA,
    U_DELTA_NO_D,
    UNCERTAINTY_OFF,
    UNCERTAINTY_ON,
)
from .small_linalg import matvec_small_array, solve_small_array

DISTURBANCE_MODES = {"none": MODE_NONE, "channel": MODE_CHANNEL, "additive": MODE_ADDITIVE}
INITIAL_MODES = ("trim", "table1")


def as_floats(a: np.ndarray) -> list[float]:
    """Plain-path accelerator for the generated kernels.

    The generated equations are scalar arithmetic; on Python floats (with the math-bound
    kernels of :mod:`ahv_blocks._plain_kernels`) they run about four times faster than on
    numpy scalars. A compiled path uses the numpy-bound kernels and the identity instead.
    """
    return a.tolist()


def _as_array(a: np.ndarray) -> np.ndarray:
    """What :func:`as_floats` is on the compiled path: the array itself."""
    return a


def true_params(u: Any, p: Any) -> Any:
    """The plant's flat true parameters ``p0 (1 + delta)`` (``delta`` for the uncertain ones,
    read from ``u``), on the plain path: a list of Python floats."""
    if p[P_UNCERTAIN] == UNCERTAINTY_OFF:
        return p[P_P0:P_P0 + N_P]
    k = U_DELTA_NO_D if p[P_MODE] == MODE_NONE else U_DELTA
    return [p[P_P0 + i] * (1.0 + u[k + i]) if i < N_UNC else p[P_P0 + i]
            for i in range(N_P)]


def _true_params_array(u: Any, p: Any) -> Any:
    """:func:`true_params` on the compiled path (its alias): the same products, into one
    array (numba builds a list element by element, once per evaluation here); without
    uncertainty, a view of ``p``."""
    if p[P_UNCERTAIN] == UNCERTAINTY_OFF:
        return p[P_P0:P_P0 + N_P]
    k = U_DELTA_NO_D if p[P_MODE] == MODE_NONE else U_DELTA
    pt = np.empty(N_P)
    for i in range(N_UNC):
        pt[i] = p[P_P0 + i] * (1.0 + u[k + i])
    for i in range(N_UNC, N_P):
        pt[i] = p[P_P0 + i]
    return pt


#: The compiled aliases of the blocks here (:attr:`blocksim.Block.compiled_aliases`): the
#: generated equations re-bound to :mod:`math`, :func:`as_floats`, :func:`true_params`, the
#: list-based solve and product stand for their numba-compatible originals (array versions:
#: the same arithmetic); the generated equations and the solve are compiled once per machine
#: (:mod:`ahv_blocks.compiled_kernels`).
COMPILED_ALIASES = K.COMPILED_ALIASES.merged(
    {as_floats: _as_array, true_params: _true_params_array, M.solve_small: solve_small_array,
     M.matvec_small: matvec_small_array},
    cached=[solve_small_array, matvec_small_array])


def resolve_params(params: Any) -> M.AHVParams:
    """``"paper"``, ``"classic"``, a parameter-file path, or an :class:`AHVParams`."""
    if isinstance(params, M.AHVParams):
        return params
    name = str(params)
    if name in M.available_parameter_sets():
        return M.AHVParams.named(name)
    return M.AHVParams.from_file(name)


class Plant(Block):
    """The AHV longitudinal dynamics as a block.

    Inputs: ``u = [beta_c, delta_e]``; ``d`` (7,) when ``disturbance`` is ``"channel"`` (the
    paper's channel-level disturbances of Table 2, applied as ``J_T(x)^-1 d`` so that each
    ``d_i`` enters exactly its channel equation; docs/paper-scenario.md, 'Disturbances') or
    ``"additive"`` (added to the seven state derivatives); ``delta`` (17,) relative deviations
    of the uncertain parameters when ``uncertainty`` is on (true parameters
    ``p0 (1 + delta)``).

    Outputs: ``x`` (7,) the state; ``aero`` (6,) ``[rho, qbar, L, D, T, M]`` with the true
    parameters; ``mach``; ``xdot`` (7,) the true state derivative.

    The initial state is the trim point at ``V0, h0`` (``initial="trim"``) or Table 1's
    ``alpha = 0`` start with the trim throttle (``initial="table1"``), unless ``x0`` is given.
    """

    def __init__(self, params: Any = "paper", V0: float = 4590.0, h0: float = 33528.0,
                 initial: str = "trim", x0: list[float] | None = None,
                 disturbance: str = "channel", uncertainty: bool = True):
        if disturbance not in DISTURBANCE_MODES:
            raise ValueError(f"Plant: disturbance must be one of {list(DISTURBANCE_MODES)}, "
                             f"got {disturbance!r}")
        if initial not in INITIAL_MODES:
            raise ValueError(f"Plant: initial must be one of {list(INITIAL_MODES)}, got "
                             f"{initial!r}")
        ap = resolve_params(params)
        ap.validate()
        self.ahv_params = ap
        self.trim_point = M.trim(ap, V=V0, h=h0)
        if x0 is None:
            x0v = np.array(self.trim_point.x, dtype=float)
            if initial == "table1":
                x0v[2] = 0.0  # alpha
                x0v[3] = 0.0  # q
        else:
            x0v = np.asarray(x0, dtype=float)
        ins = {"u": Port((2,))}
        if disturbance != "none":
            ins["d"] = Port((7,))
        if uncertainty:
            ins["delta"] = Port((N_UNC,))
        self.input_layout = PLANT_INPUTS[disturbance != "none", bool(uncertainty)]
        super().__init__(
            inputs=ins,
            outputs={"x": Port((7,), reads=()),
                     "aero": Port((6,), reads=tuple(k for k in ("u", "delta") if k in ins)),
                     "mach": Port((), reads=()), "xdot": Port((7,))},
            n_states=7,
            params={"mode": DISTURBANCE_MODES[disturbance],
                    "uncertain": UNCERTAINTY_ON if uncertainty else UNCERTAINTY_OFF,
                    "p0": ap.to_vector()},
            x0=x0v,
            state_names=M.STATE_NAMES,
        )

    scalar_kernel = True
    param_layout = PLANT_PARAMS
    batch_forms = {"outputs": plant_outputs, "derivatives": plant_xdot,
                   "state_outputs": plant_state_outputs}
    compiled_aliases = COMPILED_ALIASES

    # Scalar style (indexing, loops, the generated scalar kernels): lists of Python floats on
    # the plain path, arrays elsewhere; the 7x7 solve of the channel-level disturbance is
    # scalar code too (model.solve_small), run only while a disturbance acts.
    # The results are fixed-size tuples (the generated kernels return tuples too): no list is
    # built per call, which matters most on the compiled path.
    @staticmethod
    def _xdot(t, x, u, p):
        pt = true_params(u, p)
        f = K.rhs(x, u, pt)
        d = U_D
        if p[P_MODE] == MODE_ADDITIVE:  # on the state derivatives
            return (f[0] + u[d], f[1] + u[d + 1], f[2] + u[d + 2], f[3] + u[d + 3],
                    f[4] + u[d + 4], f[5] + u[d + 5], f[6] + u[d + 6])
        if p[P_MODE] == MODE_CHANNEL:  # J_T(x)^-1 d
            active = False
            for i in range(7):
                if u[d + i] != 0.0:
                    active = True
            if active:
                # scalar elimination, not np.linalg.solve: the same on both paths, and
                # numba's generic solve was a third of the AHV loop's compile time
                c = M.solve_small(K.channel_jacobian(x, p[P_P0:P_P0 + N_P]), u[d:d + 7])
                return (f[0] + c[0], f[1] + c[1], f[2] + c[2], f[3] + c[3], f[4] + c[4],
                        f[5] + c[5], f[6] + c[6])
        return f

    @staticmethod
    def outputs(t, x, u, p):
        pt = true_params(u, p)
        mach = x[0] / M.speed_of_sound_1d(x[4])
        return ((x[0], x[1], x[2], x[3], x[4], x[5], x[6]) + K.aero(x, u, pt) + (mach,)
                + Plant._xdot(t, x, u, p))

    @staticmethod
    def derivatives(t, x, u, p):
        return Plant._xdot(t, x, u, p)

    @staticmethod
    def state_outputs(t, x, u, p):
        """The outputs that depend on the state only, ``x`` and ``mach``, concatenated.

        The schedule evaluates these early (the controller reads ``x``) and the feedthrough
        outputs (``aero``, ``xdot``) later, only where they are logged.
        """
        return (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[0] / M.speed_of_sound_1d(x[4]))

    def output_function_for(self, ports):
        return self.state_outputs if ports == ("x", "mach") else None

    def explain(self, t, x, u, p):
        J = np.array(M.channel_jacobian_1d(x, p[P_P0:P_P0 + N_P])).reshape((7, 7))
        return (f"state {dict(zip(M.STATE_NAMES, np.round(x, 6).tolist(), strict=True))}, "
                f"channel Jacobian condition number {np.linalg.cond(J):.3g}")


class ChannelLinearization(Block):
    """Measured state -> channel states and the input-affine top derivatives (nominal model).

    Outputs ``v = [V, V', V'']``, ``h = [h, h', h'', h''']``, ``F`` (2,) and ``B`` (2, 2) with
    ``[V''', h''''] = F + B u``, all computed exactly from ``x`` by the generated Lie
    derivatives of the nominal parameter set.
    """

    scalar_kernel = True
    param_layout = NOMINAL_PARAMS
    batch_forms = {"outputs": channel_linearization}
    compiled_aliases = COMPILED_ALIASES

    def __init__(self, params: Any = "paper"):
        ap = resolve_params(params)
        ap.validate()
        super().__init__(
            inputs={"x": Port((7,))},
            outputs={"v": Port((3,)), "h": Port((4,)), "F": Port((2,)), "B": Port((2, 2))},
            params={"p0": ap.to_vector()},
        )

    @staticmethod
    def outputs(t, x, u, p):
        return K.channel_terms(u, p)


class LumpedDisturbance(Block):
    """Ground truth for the observers: the lumped disturbance at every channel level.

    ``d = J_T(x) x'_true - [v2, v3, F_v + B_v u, h2, h3, h4, F_h + B_h u]`` with the nominal
    model (docs/paper-scenario.md, 'Ground truth for the observers'): what each observer's
    ``d_hat`` should follow. Inputs ``x``, ``xdot`` (the plant's true derivative) and ``u``
    (the applied input).
    """

    param_layout = NOMINAL_PARAMS
    input_layout = LUMPED_INPUTS
    batch_forms = {"outputs": lumped_disturbance}
    compiled_aliases = COMPILED_ALIASES

    def __init__(self, params: Any = "paper"):
        ap = resolve_params(params)
        ap.validate()
        super().__init__(
            inputs={"x": Port((7,)), "xdot": Port((7,)), "u": Port((2,))},
            outputs={"d": Port((7,))},
            params={"p0": ap.to_vector()},
        )

    @staticmethod
    def outputs(t, x, u, p):
        xs = as_floats(u[LUMPED_U_X:LUMPED_U_X + 7])
        pf = as_floats(p)
        ct = K.channel_terms(xs, pf)
        b0, b1 = u[LUMPED_U_U], u[LUMPED_U_U + 1]
        top_v = ct[7] + ct[9] * b0 + ct[10] * b1
        top_h = ct[8] + ct[11] * b0 + ct[12] * b1
        # J_T(x) x'_true in scalar code (no arrays, no BLAS call), the same on both paths
        jx = M.matvec_small(K.channel_jacobian(xs, pf),
                            as_floats(u[LUMPED_U_XDOT:LUMPED_U_XDOT + 7]))
        return (jx[0] - ct[1], jx[1] - ct[2], jx[2] - top_v, jx[3] - ct[4], jx[4] - ct[5],
                jx[5] - ct[6], jx[6] - top_h)


class TrimInput(Block):
    """The trim input ``u = [beta_c, delta_e]`` of a parameter set at ``V0, h0`` (constant).

    Holds the open-loop plant at its operating point, e.g. for ``blocksim linearize``.
    """

    scalar_kernel = True

    def __init__(self, params: Any = "paper", V0: float = 4590.0, h0: float = 33528.0):
        ap = resolve_params(params)
        ap.validate()
        self.trim_point = M.trim(ap, V=V0, h=h0)
        super().__init__(outputs={"u": Port((2,), reads=())},
                         params={"u_trim": np.asarray(self.trim_point.u, dtype=float)})

    @staticmethod
    def outputs(t, x, u, p):
        return p

