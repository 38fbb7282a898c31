"""The README's tour (examples/tour.py) runs as written."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_tour_runs(capsys):
    ns = runpy.run_path(str(ROOT / "examples" / "tour.py"), run_name="tour")
    out = capsys.readouterr().out
    assert "pendulum_loop: 4 blocks" in out
    op = ns["op"]
    # 20 (0.3 - theta) = 9.81 sin(theta)
    assert 20 * (0.3 - op.x[0]) == pytest.approx(9.81 * np.sin(op.x[0]), abs=1e-9)
    assert np.all(np.real(ns["sys"].poles()) < 0)
    assert ns["res"]["plant.theta"][-1] == pytest.approx(op.x[0], abs=0.01)


def test_readme_quotes_the_tour():
    readme = (ROOT / "README.md").read_text()
    tour = (ROOT / "examples" / "tour.py").read_text()
    for line in ("class Pendulum(Block):", 'd.add("plant", Pendulum())',
                 "sys = bs.linearize(model, op.x, t=2.0"):
        assert line in tour and line in readme
