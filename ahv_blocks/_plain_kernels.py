"""The generated AHV kernels, re-bound for the plain Python path.

:mod:`ahv_blocks._model_generated` is written with ``np.sin``/``np.cos``/``np.exp`` so that it
works on batches and under numba. Called with Python floats one point at a time, numpy's
ufunc dispatch costs about 1 us per call and dominates. Here the *same source* is compiled a
second time with ``np`` bound to the scalar functions of :mod:`math`: no second copy of the
equations, about three times faster per call on the plain path. Call these with lists of
Python floats (``array.tolist()``). :data:`COMPILED_ALIASES` maps each to its original, which
the compiled path calls instead; the blocks calling these declare it
(:attr:`blocksim.Block.compiled_aliases`).
"""

from __future__ import annotations

import inspect
import math
import types

from . import _model_generated as _gen
from .compiled_kernels import CompiledAliases

_SCALAR_NP = types.SimpleNamespace(sin=math.sin, cos=math.cos, exp=math.exp, sqrt=math.sqrt)


def _rebind() -> dict:
    env: dict = {"__name__": f"{__name__}.rebound"}
    exec(compile(inspect.getsource(_gen), _gen.__file__, "exec"), env)  # our generated module
    env["np"] = _SCALAR_NP
    return env


_env = _rebind()

rhs = _env["rhs"]
rhs_jacobian = _env["rhs_jacobian"]
aero = _env["aero"]
channel_map = _env["channel_map"]
channel_terms = _env["channel_terms"]
channel_jacobian = _env["channel_jacobian"]

_NAMES = ("rhs", "rhs_jacobian", "aero", "channel_map", "channel_terms", "channel_jacobian")

#: Re-bound function -> its numpy-bound original: the compiled path calls the originals (numba
#: compiles those; it cannot compile functions whose ``np`` is a namespace of math functions),
#: as numba dispatchers cached on disk once per machine
#: (:class:`ahv_blocks.compiled_kernels.CompiledAliases`).
COMPILED_ALIASES = CompiledAliases({_env[_name]: getattr(_gen, _name) for _name in _NAMES},
                                   cached=[getattr(_gen, _name) for _name in _NAMES])
