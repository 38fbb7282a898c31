"""Open-loop analysis of the plant: linearisation at trim, modes, and the generated doc page."""

from __future__ import annotations

import numpy as np
import pytest

from ahv_blocks import analysis
from ahv_blocks import model as M

from .conftest import ROOT


@pytest.mark.parametrize("params", ["paper", "classic"])
def test_linearisation_at_trim(params):
    sys = analysis.open_loop(params)
    assert sys.nstates == 7 and sys.ninputs == 2 and sys.noutputs == 7
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    # against the exact Jacobian of the model at the same trim point
    tr = M.trim(M.AHVParams.named(params), V=4590.0, h=33528.0)
    A_ex, B_ex = M.derivatives_jacobian(tr.x, tr.u, M.AHVParams.named(params))
    scale = np.maximum(np.abs(A_ex), 1e-12 * np.abs(A_ex).max())
    assert np.all(np.abs(A - A_ex) <= 1e-5 * scale + 1e-9)
    assert np.allclose(B, B_ex, rtol=1e-6, atol=1e-9)
    names = [m.name for m in analysis.classify_modes(A)]
    assert names.count("engine") == 1
    assert "short period (unstable)" in names and "phugoid" in names
    poles = np.linalg.eigvals(A)
    # the engine's second-order model: wn = 5 rad/s, zeta = 0.7
    assert np.min(np.abs(poles - complex(-3.5, 5 * np.sqrt(1 - 0.49)))) < 1e-6


def test_open_loop_doc_is_generated_by_the_code():
    # docs/open-loop.md must be exactly what `python -m ahv_blocks.analysis --markdown` writes
    doc = (ROOT / "docs" / "open-loop.md").read_text()
    for params in ("paper", "classic"):
        assert analysis.report(params) in doc
