"""Batch forms of the AHV blocks' kernels (see :mod:`blocksim.backends.batch.forms`).

The kernels of these blocks branch on values (is a disturbance acting? is ``B`` singular? has
the disturbance switched on?) or solve linear systems, so the engine cannot run them on rows
unchanged. Their batch forms here call the same generated model functions
(:mod:`ahv_blocks._model_generated` works on rows: ``x`` of shape (7, N)), replace each branch
by a mask over the variants and each solve by one batched solve. The engine checks every form
against its kernel on a probe before it uses it.

Each block declares its forms on the class (``Plant.batch_forms = {"outputs": plant_outputs,
...}``, :attr:`blocksim.Block.batch_forms`). This module needs only the model functions and the
named offsets of :mod:`ahv_blocks.layouts`: it does not import the blocks, which import it.
"""

from __future__ import annotations

import numpy as np

from . import _model_generated as G
from . import model as M
from .layouts import (
    DECOUPLING_U_B,
    DECOUPLING_U_F,
    DECOUPLING_U_NU,
    LUMPED_U_U,
    LUMPED_U_X,
    LUMPED_U_XDOT,
    MODE_ADDITIVE,
    MODE_CHANNEL,
    MODE_NONE,
    N_P,
    N_UNC,
    P_DIST_AMP,
    P_DIST_FREQ,
    P_DIST_PHASE,
    P_DIST_SCALE,
    P_DIST_T_ON,
    P_MAX_CONDITION,
    P_MODE,
    P_P0,
    P_UNC_LAMBDA,
    P_UNC_OFFSETS,
    P_UNC_OMEGA,
    P_UNC_PHASE,
    P_UNC_T_ON,
    P_UNC_WEIGHTS,
    P_UNCERTAIN,
    U_D,
    U_DELTA,
    U_DELTA_NO_D,
    UNCERTAINTY_OFF,
)


def _rows(values: tuple, n: int) -> np.ndarray:
    """A generated function's tuple of rows (or constants) as an array (len, n)."""
    out = np.empty((len(values), n))
    for i, v in enumerate(values):
        out[i] = v
    return out


def _matrices(flat: tuple, n: int, k: int) -> np.ndarray:
    """A row-major k x k matrix given as k*k rows over the batch: shape (n, k, k)."""
    return _rows(flat, n).T.reshape(n, k, k)


# -- the plant ------------------------------------------------------------------------------------
def _true_params(u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rows of the true parameters ``p0 (1 + delta)`` (plant.true_params over a batch).

    ``mode`` and ``uncertain`` fix the block's input layout, so all variants share them.
    """
    p0 = p[P_P0:P_P0 + N_P]
    if p[P_UNCERTAIN][0] == UNCERTAINTY_OFF:
        return p0
    k = U_DELTA_NO_D if p[P_MODE][0] == MODE_NONE else U_DELTA
    pt = p0.copy()
    pt[:N_UNC] = p0[:N_UNC] * (1.0 + u[k:k + N_UNC])
    return pt


def plant_xdot(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``Plant._xdot`` (the plant's derivatives) over a batch: the channel-level disturbance
    solved for the variants on which it acts."""
    n = x.shape[1]
    f = _rows(G.rhs(x, u, _true_params(u, p)), n)
    mode = p[P_MODE][0]
    if mode == MODE_ADDITIVE:
        return f + u[U_D:U_D + 7]
    if mode == MODE_CHANNEL:
        d = u[U_D:U_D + 7]
        cols = np.flatnonzero(np.any(d != 0.0, axis=0))
        if cols.size:
            J = _matrices(G.channel_jacobian(x[:, cols], p[P_P0:P_P0 + N_P][:, cols]), cols.size,
                          7)
            f[:, cols] += np.linalg.solve(J, d[:, cols].T[..., None])[..., 0].T
    return f


def plant_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    mach = x[0] / M.speed_of_sound(x[4])
    return (*x, *G.aero(x, u, _true_params(u, p)), mach, *plant_xdot(t, x, u, p))


def plant_state_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return (*x, x[0] / M.speed_of_sound(x[4]))



# -- channel linearisation and its ground truth ------------------------------------------------
def channel_linearization(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return G.channel_terms(u, p)


def lumped_disturbance(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    n = u.shape[1]
    xs = u[LUMPED_U_X:LUMPED_U_X + 7]
    J = _matrices(G.channel_jacobian(xs, p), n, 7)
    ct = _rows(G.channel_terms(xs, p), n)
    b0, b1 = u[LUMPED_U_U], u[LUMPED_U_U + 1]
    top_v = ct[7] + ct[9] * b0 + ct[10] * b1
    top_h = ct[8] + ct[11] * b0 + ct[12] * b1
    nominal = np.stack([ct[1], ct[2], top_v, ct[4], ct[5], ct[6], top_h])
    return np.einsum("nij,jn->in", J, u[LUMPED_U_XDOT:LUMPED_U_XDOT + 7]) - nominal



# -- decoupling -----------------------------------------------------------------------------------
def _condition_rows(b00: np.ndarray, b01: np.ndarray, b10: np.ndarray,
                    b11: np.ndarray) -> np.ndarray:
    """:func:`ahv_blocks.decoupling.condition_2x2` over rows (inf where singular)."""
    fro2 = b00 * b00 + b01 * b01 + b10 * b10 + b11 * b11
    det = np.abs(b00 * b11 - b01 * b10)
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))
    smax2 = 0.5 * (fro2 + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        smin2 = det * det / smax2
        cond = np.sqrt(smax2 / smin2)
    return np.where(det == 0.0, np.inf, cond)


def decoupling(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    b = DECOUPLING_U_B
    b00, b01, b10, b11 = u[b], u[b + 1], u[b + 2], u[b + 3]
    r0 = u[DECOUPLING_U_NU] - u[DECOUPLING_U_F]
    r1 = u[DECOUPLING_U_NU + 1] - u[DECOUPLING_U_F + 1]
    det = b00 * b11 - b01 * b10
    ok = _condition_rows(b00, b01, b10, b11) <= p[P_MAX_CONDITION]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(ok, (b11 * r0 - b01 * r1) / det, np.nan),
                np.where(ok, (b00 * r1 - b10 * r0) / det, np.nan))



# -- disturbance and uncertainty schedules --------------------------------------------------------
def channel_disturbance_into(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
                      y: np.ndarray) -> None:
    on = t >= p[P_DIST_T_ON]
    for i in range(7):
        acc = 0.0
        for j in range(2):
            k = 2 * i + j
            acc = acc + p[P_DIST_AMP + k] * np.sin(p[P_DIST_FREQ + k] * t + p[P_DIST_PHASE + k])
        y[i] = np.where(on, p[P_DIST_SCALE] * acc, 0.0)


def uncertainty_schedule_into(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
                      y: np.ndarray) -> None:
    on = t >= p[P_UNC_T_ON]
    a = p[P_UNC_LAMBDA] * 0.01 * np.sin(p[P_UNC_OMEGA] * t + p[P_UNC_PHASE])
    for i in range(N_UNC):
        y[i] = np.where(on, p[P_UNC_OFFSETS + i] + a * p[P_UNC_WEIGHTS + i], 0.0)

