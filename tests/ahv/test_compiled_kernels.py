"""The AHV blocks' large kernels: numba dispatchers cached on disk, made on first use."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ahv_blocks import _model_generated as G
from ahv_blocks import _plain_kernels as K
from ahv_blocks import plant
from ahv_blocks.compiled_kernels import CompiledAliases
from ahv_blocks.small_linalg import (
    matvec_small,
    matvec_small_array,
    solve_small,
    solve_small_array,
)


def test_importing_the_blocks_does_not_import_numba():
    code = "import sys, ahv_blocks.plant, ahv_blocks.registry; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_generated_equations_and_solve_are_cached_dispatchers():
    numba = pytest.importorskip("numba")
    from numba.core.dispatcher import Dispatcher

    aliases = plant.COMPILED_ALIASES
    for name in ("rhs", "aero", "channel_terms", "channel_jacobian"):
        disp = aliases[getattr(K, name)]
        assert isinstance(disp, Dispatcher) and disp.py_func is getattr(G, name)
        assert type(disp._cache).__name__ == "FunctionCache"  # numba's disk cache
    for plain, array in ((solve_small, solve_small_array), (matvec_small, matvec_small_array)):
        disp = aliases[plain]
        assert isinstance(disp, Dispatcher) and disp.py_func is array
    # the small ones stay plain functions, for the converter to inline
    assert not isinstance(aliases[plant.true_params], Dispatcher)
    assert numba is not None


def test_compiled_aliases_mapping():
    def a(x):
        return x

    def b(x):
        return x

    al = CompiledAliases({a: b})
    assert list(al) == [a] and len(al) == 1 and al[a] is b
    merged = al.merged({b: a})
    assert set(merged) == {a, b} and merged[b] is a


def test_array_versions_give_the_bits_of_the_list_versions():
    import numpy as np

    rng = np.random.default_rng(5)
    a = rng.standard_normal(49) + 7 * np.eye(7).ravel()
    b = rng.standard_normal(7)
    assert solve_small_array(a, b).tolist() == solve_small(a.tolist(), b.tolist())
    assert matvec_small_array(a, b).tolist() == matvec_small(a.tolist(), b.tolist())
