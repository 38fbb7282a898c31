"""Fixed names and orderings of the AHV model's vectors.

This module is the one place where the order of the state, input and parameter vectors is
written down. It imports nothing, so both the offline code generator
(:mod:`ahv_blocks.codegen.generate_model`) and the run-time model (:mod:`ahv_blocks.model`) can use
it without a cycle; the generated module embeds a copy, and :mod:`ahv_blocks.model` refuses to
import if the copy is stale.
"""

from __future__ import annotations

#: State vector ``x`` (SI units, angles in rad).
STATE_NAMES: tuple[str, ...] = ("V", "gamma", "alpha", "q", "h", "beta", "beta_dot")

#: Input vector ``u``: commanded throttle (dimensionless) and elevator deflection (rad).
INPUT_NAMES: tuple[str, ...] = ("beta_c", "delta_e")

#: The 17 parameters the paper treats as uncertain, ``i = i0 (1 + Delta_i)``, in the paper's order.
UNCERTAIN_PARAMS: tuple[str, ...] = (
    "m", "s", "cbar", "ce", "Iyy",
    "CL_a",
    "CD_a2", "CD_a", "CD_0",
    "CT_b", "CT_0",
    "CM_a2", "CM_a", "CM_0",
    "CMq_a2", "CMq_a", "CMq_0",
)  # fmt: skip

#: Parameters that stay at their nominal value under the paper's uncertainty model.
FIXED_PARAMS: tuple[str, ...] = (
    "mu", "R_E", "rho0", "h0", "hs", "zeta", "wn",
    "CT_b_hi", "CT_0_hi",
)  # fmt: skip

#: Order of the flat parameter vector ``p``: the uncertain ones first, so that the uncertainty mask
#: is simply ``[1]*17 + [0]*9``.
PARAM_NAMES: tuple[str, ...] = UNCERTAIN_PARAMS + FIXED_PARAMS

#: Channel (output-linearisation) coordinates, the rows of the channel map.
CHANNEL_NAMES: tuple[str, ...] = ("V", "V_d1", "V_d2", "h", "h_d1", "h_d2", "h_d3")

#: Aerodynamic and propulsive quantities returned by the generated ``aero`` kernel.
AERO_NAMES: tuple[str, ...] = ("rho", "qbar", "L", "D", "T", "M")
