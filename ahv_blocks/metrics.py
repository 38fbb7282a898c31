"""Scenario metrics: tracking errors, recovery, input use and observer quality.

Computed from a :class:`blocksim.SimulationResult` of the Figure 1 loop through the column
table of :func:`ahv_blocks.scenario.columns`; the same functions serve the main job, the tests
and robustness campaigns.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .disturbances import LEVELS

#: Table 3 limits.
BETA_C_LIMITS = (0.0, 1.0)
DELTA_E_LIMITS = (-0.52, 0.52)


def recovery_time(t: np.ndarray, err: np.ndarray, t_event: float, tol: float) -> float:
    """Time after ``t_event`` until ``|err|`` is back within ``tol`` for good (0 if it never
    left; ``inf`` if it is still outside at the end)."""
    after = t >= t_event
    outside = np.nonzero(after & (np.abs(err) > tol))[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return float("inf")
    return float(t[last + 1] - t_event)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def scenario_metrics(cols: Mapping[str, np.ndarray], *, t_switch: float = 150.0,
                     settle: float = 1.0, tol_V: float = 0.01, tol_h: float = 0.01,
                     ) -> dict:
    """Metrics of one run.

    Args:
        cols: the columns of :func:`ahv_blocks.scenario.columns`.
        t_switch: when disturbances and uncertainty switch on.
        settle: the observer-error statistics use ``t > t_switch + settle`` (151-300 s).
        tol_V, tol_h: tolerances of the recovery time (m/s, m).
    """
    t = cols["t"]
    eV = cols["V"] - cols["V_ref"]
    eh = cols["h"] - cols["h_ref"]
    pre, post = t < t_switch, t >= t_switch
    obs = t > t_switch + settle
    out: dict = {
        "max_abs_eV_before": float(np.max(np.abs(eV[pre]))) if pre.any() else float("nan"),
        "max_abs_eV_after": float(np.max(np.abs(eV[post]))) if post.any() else float("nan"),
        "max_abs_eh_before": float(np.max(np.abs(eh[pre]))) if pre.any() else float("nan"),
        "max_abs_eh_after": float(np.max(np.abs(eh[post]))) if post.any() else float("nan"),
        "max_abs_eV": float(np.max(np.abs(eV))),
        "max_abs_eh": float(np.max(np.abs(eh))),
        "V_end": float(cols["V"][-1]),
        "h_end": float(cols["h"][-1]),
        "recovery_tolerance_V": tol_V,
        "recovery_tolerance_h": tol_h,
        "recovery_time_V": recovery_time(t, eV, t_switch, tol_V) if post.any() else float("nan"),
        "recovery_time_h": recovery_time(t, eh, t_switch, tol_h) if post.any() else float("nan"),
    }
    for name, (lo, hi) in (("beta_c", BETA_C_LIMITS), ("delta_e", DELTA_E_LIMITS)):
        applied, cmd = cols[name], cols[f"{name}_cmd"]
        out[f"{name}_min"] = float(np.min(applied))
        out[f"{name}_max"] = float(np.max(applied))
        out[f"{name}_saturated"] = bool(np.any((cmd < lo) | (cmd > hi)))
        out[f"{name}_inside_limits"] = bool(np.all((applied > lo) & (applied < hi)))
    ratios = {}
    for lvl in LEVELS:
        err = cols[f"dhat_{lvl}"][obs] - cols[f"dtrue_{lvl}"][obs]
        rms_true = _rms(cols[f"dtrue_{lvl}"][obs])
        ratios[lvl] = {"rms_error": _rms(err), "rms_disturbance": rms_true,
                       "ratio": _rms(err) / rms_true if rms_true > 0 else float("nan")}
    out["ndo"] = ratios
    return out


def check_criteria(m: Mapping, cols: Mapping[str, np.ndarray], *, V_final: float,
                   h_final: float, t_switch: float = 150.0, settle: float = 1.0
                   ) -> dict[str, bool | None]:
    """Pass/fail of each acceptance criterion for one run; ``None`` where it does not apply.

    The end-value criteria apply once the references have settled (within 0.01 of their final
    values at the last sample); the observer criterion needs samples after ``t_switch + settle``.
    """
    settled = (abs(cols["V_ref"][-1] - V_final) < 0.01 and abs(cols["h_ref"][-1] - h_final)
               < 0.01)
    observed = bool(np.any(cols["t"] > t_switch + settle))
    return {
        "|V - V_ref| < 0.2 m/s at every time": m["max_abs_eV"] < 0.2,
        "|h - h_ref| < 0.25 m at every time": m["max_abs_eh"] < 0.25,
        f"V ends within 0.05 of {V_final:g} m/s": (abs(m["V_end"] - V_final) < 0.05
                                                    if settled else None),
        f"h ends within 0.05 of {h_final:g} m": (abs(m["h_end"] - h_final) < 0.05
                                                  if settled else None),
        "inputs strictly inside their limits": (m["beta_c_inside_limits"]
                                                and m["delta_e_inside_limits"]),
        "each NDO RMS error < 20% of its disturbance's RMS (after switch-on + 1 s)": (
            all(v["ratio"] < 0.2 for v in m["ndo"].values()) if observed else None),
    }
