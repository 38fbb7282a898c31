"""Stability margins and frequency-response figures of a loop transfer, via python-control.

:func:`loop_margins` gives the classical margins of a SISO loop (gain, phase and delay margin
with their crossover frequencies, from ``control.stability_margins``) and the disk margins
(``control.disk_margins``, balanced skew); for a MIMO loop the disk margins of the whole loop
and the largest singular value. :func:`bode_figure`, :func:`nyquist_figure` and
:func:`sigma_figure` draw with python-control's own plots and save a file.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop transfer ``L`` (convention of
    :func:`~blocksim.analysis.loops.loop_transfer`).

    Attributes:
        name: the loop's name.
        gain_margin: factor (``inf`` if none), ``gain_margin_db`` in dB, at ``w_phase``
            (the phase crossover, rad/s).
        phase_margin: degrees, at ``w_gain`` (the gain crossover, rad/s).
        delay_margin: seconds (``phase_margin`` in rad over ``w_gain``).
        stability_margin: the smallest distance of ``L(jw)`` to -1, at ``w_stability``.
        disk_margin, disk_gain_margin, disk_phase_margin: the balanced disk margin ``alpha``,
            the gain range it guarantees (factor, upper side) and the phase (degrees);
            ``nan`` if python-control has no ``disk_margins``.
        inputs: the loop's size (1 for SISO).
    """

    name: str
    gain_margin: float
    phase_margin: float
    delay_margin: float
    stability_margin: float
    w_phase: float
    w_gain: float
    w_stability: float
    disk_margin: float
    disk_gain_margin: float
    disk_phase_margin: float
    inputs: int = 1

    @property
    def gain_margin_db(self) -> float:
        """The gain margin in dB."""
        g = self.gain_margin
        return 20.0 * math.log10(g) if g > 0 and math.isfinite(g) else (
            math.inf if g == math.inf else math.nan)

    def lines(self) -> list[str]:
        """The margins in words, one per line."""
        out = [f"loop {self.name}"]
        if self.inputs == 1:
            out += [f"  gain margin   {_num(self.gain_margin)} ({_num(self.gain_margin_db)} dB)"
                    f" at {_num(self.w_phase)} rad/s (phase crossover)",
                    f"  phase margin  {_num(self.phase_margin)} deg at {_num(self.w_gain)} "
                    "rad/s (gain crossover)",
                    f"  delay margin  {_num(self.delay_margin)} s",
                    f"  stability margin (min |1 + L|) {_num(self.stability_margin)} at "
                    f"{_num(self.w_stability)} rad/s"]
        out.append(f"  disk margin   {_num(self.disk_margin)}: gain within "
                   f"[{_num(1 / self.disk_gain_margin if self.disk_gain_margin else math.nan)},"
                   f" {_num(self.disk_gain_margin)}], phase +-{_num(self.disk_phase_margin)} deg"
                   + ("" if self.inputs == 1 else f" (all {self.inputs} channels at once)"))
        return out


def _num(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return "inf" if v == math.inf else f"{v:.6g}"


def default_omega(L: Any, n: int = 2000) -> np.ndarray:
    """A log grid of frequencies four decades around the loop's poles and zeros."""
    import control

    w = np.abs(np.concatenate([np.asarray(control.poles(L)), np.atleast_1d(
        np.asarray(control.zeros(L)) if L.ninputs == 1 == L.noutputs else [])]))
    w = w[(w > 0) & np.isfinite(w)]
    lo, hi = (w.min(), w.max()) if w.size else (1.0, 1.0)
    return np.logspace(math.log10(lo) - 3, math.log10(hi) + 3, n)


def loop_margins(L: Any, name: str | None = None, omega: Sequence[float] | None = None
                 ) -> LoopMargins:
    """The margins of loop transfer ``L`` (``control.StateSpace`` or ``TransferFunction``).

    A SISO loop gets ``control.stability_margins`` (gain, phase, stability margin and
    crossovers; the delay margin from them) and ``control.disk_margins``; a MIMO loop the
    disk margins only, over ``omega`` (default :func:`default_omega`).
    """
    import control

    name = name or getattr(L, "name", "L")
    w = default_omega(L) if omega is None else np.asarray(omega, dtype=float)
    siso = L.ninputs == 1 and L.noutputs == 1
    nan = math.nan
    gm = pm = sm = wpc = wgc = wms = dm = nan
    if siso:
        with warnings.catch_warnings():  # a pole at s = 0 gives nan in python-control's search
            warnings.simplefilter("ignore", RuntimeWarning)
            gm, pm, sm, wpc, wgc, wms = (float(v) for v in control.stability_margins(L))
        dm = (math.radians(pm) / wgc if math.isfinite(pm) and wgc and math.isfinite(wgc)
              else nan)
        if dm < 0:  # a negative phase margin: the loop is unstable, no delay is tolerated
            dm = 0.0
    dmar, dgm, dpm = disk_margins(L, w)
    return LoopMargins(name, gm, pm, dm, sm, wpc, wgc, wms, dmar, dgm, dpm, L.ninputs)


def structured_norm(M: np.ndarray) -> float:
    """The D-scaled upper bound of the structured singular value of ``M`` for independent
    complex scalar perturbations, one per loop: ``min_D sigma_max(D M D^-1)``, ``D``
    positive diagonal (exact for up to three loops). This is what python-control's MIMO
    disk margin takes from slycot's ``ab13md``; here by ``scipy.optimize`` over ``log D``."""
    from scipy.optimize import minimize

    k = M.shape[0]
    if k == 1:
        return float(abs(M[0, 0]))

    def smax(z: np.ndarray) -> float:
        d = np.exp(np.concatenate([[0.0], z]))
        return float(np.linalg.norm(d[:, None] * M / d[None, :], 2))

    if k == 2:  # one scaling: sigma_max(D M D^-1) is convex in log d
        from scipy.optimize import minimize_scalar

        r = minimize_scalar(lambda z: smax(np.array([z])), bracket=(-1.0, 1.0),
                            method="brent", options={"xtol": 1e-10})
        return float(min(r.fun, smax(np.zeros(1))))
    best = minimize(smax, np.zeros(k - 1), method="Nelder-Mead",
                    options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 4000})
    return float(min(best.fun, smax(np.zeros(k - 1))))


def disk_margins(L: Any, omega: Sequence[float], skew: float = 0.0
                 ) -> tuple[float, float, float]:
    """Worst-case disk margin ``alpha``, disk gain margin (factor) and disk phase margin
    (degrees) of ``L`` over ``omega``, perturbations in all loops at once and independent.

    SISO: ``control.disk_margins``. MIMO: python-control needs slycot for the structured
    norm of ``S + (skew - 1)/2 I``; without it :func:`structured_norm` computes the same
    bound, and the margins follow by python-control's formulas.
    """
    import control

    w = np.asarray(omega, dtype=float)
    use_control = L.ninputs == 1 or _has_slycot()
    if use_control:
        dm, dgm_db, dpm = (float(v) for v in control.disk_margins(L, w, skew=skew))
        return dm, (10 ** (dgm_db / 20.0) if math.isfinite(dgm_db) else dgm_db), dpm
    k = L.ninputs
    resp = np.asarray(L(1j * w)).reshape(k, k, w.size)
    eye = np.eye(k)
    mu = np.array([structured_norm(np.linalg.inv(eye + resp[:, :, i]) + 0.5 * (skew - 1) * eye)
                   for i in range(w.size)])
    dm = float(np.min(1.0 / mu))
    with np.errstate(divide="ignore", invalid="ignore"):
        g_min = (1 - 0.5 * dm * (1 - skew)) / (1 + 0.5 * dm * (1 + skew))
        g_max = (1 + 0.5 * dm * (1 - skew)) / (1 - 0.5 * dm * (1 + skew))
        gain = float(np.minimum(1 / g_min, g_max))
    gain = math.inf if math.isnan(gain) else gain
    if math.isinf(g_max):
        phase = 90.0
    else:
        c = (1 + g_min * g_max) / (g_min + g_max)
        phase = math.inf if abs(c) >= 1.0 else math.degrees(math.acos(c))
    return dm, gain, phase


def _has_slycot() -> bool:
    import importlib.util

    return importlib.util.find_spec("slycot") is not None


def connected_part(L: Any) -> Any:
    """``L`` without the states no input reaches or no output sees, by the structure of
    ``A, B, C`` (exact: the transfer function is unchanged; no tolerance as in ``minreal``)."""
    import control
    import networkx as nx

    A, B, C = (np.asarray(M, dtype=float) for M in (L.A, L.B, L.C))
    n = A.shape[0]
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    g.add_edges_from((j, i) for i, j in zip(*np.nonzero(A), strict=True) if i != j)
    reach = set(np.nonzero(np.any(B != 0, axis=1))[0].tolist())
    for k in list(reach):
        reach |= nx.descendants(g, k)
    seen = set(np.nonzero(np.any(C != 0, axis=0))[0].tolist())
    for k in list(seen):
        seen |= nx.ancestors(g, k)
    keep = sorted(reach & seen)
    return control.StateSpace(A[np.ix_(keep, keep)], B[keep], C[:, keep], L.D,
                              inputs=L.input_labels, outputs=L.output_labels,
                              name=getattr(L, "name", None))


def _save(fig: Any, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=90)
    return p


def bode_figure(loops: Sequence[Any], path: str | Path, omega: Sequence[float] | None = None,
                title: str | None = None) -> Path:
    """A Bode plot of the loops (python-control's ``bode_plot`` with the margins shown for a
    single SISO loop), saved to ``path``."""
    import control
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 5.5))
    w = default_omega(loops[0], 600) if omega is None else omega
    resp = [control.frequency_response(L, w) for L in loops]
    siso = len(loops) == 1 and loops[0].ninputs == 1
    control.bode_plot(resp, display_margins=siso or None, title=title or "",
                      label=[getattr(L, "name", f"L{k}") for k, L in enumerate(loops)])
    out = _save(fig, path)
    plt.close(fig)
    return out


def nyquist_figure(loops: Sequence[Any], path: str | Path,
                   omega: Sequence[float] | None = None, title: str | None = None) -> Path:
    """A Nyquist plot of SISO loops (python-control's ``nyquist_plot``), saved to ``path``."""
    import control
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6, 5))
    loops = [connected_part(L) for L in loops]  # e.g. a logged integral's state
    control.nyquist_plot(list(loops), omega, title=title or "",
                         label=[getattr(L, "name", f"L{k}") for k, L in enumerate(loops)])
    out = _save(fig, path)
    plt.close(fig)
    return out


def sigma_figure(loops: Sequence[Any], path: str | Path, omega: Sequence[float] | None = None,
                 title: str | None = None) -> Path:
    """Singular values of MIMO loops (python-control's ``singular_values_plot``)."""
    import control
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 4))
    w = default_omega(loops[0], 600) if omega is None else omega
    control.singular_values_plot(list(loops), w, title=title or "",
                                 label=[getattr(L, "name", f"L{k}") for k, L in enumerate(loops)])
    out = _save(fig, path)
    plt.close(fig)
    return out


__all__ = ["LoopMargins", "bode_figure", "connected_part", "default_omega", "disk_margins",
           "loop_margins", "nyquist_figure", "sigma_figure", "structured_norm"]
