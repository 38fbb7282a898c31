"""Offline code generation for :mod:`ahv_blocks` (needs sympy; not used at simulation time)."""
